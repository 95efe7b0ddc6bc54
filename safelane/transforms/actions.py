"""highway-env's discrete meta-action indices (``DiscreteMetaAction``): the one place each is
spelled. The lateral set (3 actions) is the first three of the meta set (5)."""

LANE_LEFT, KEEP_LANE, LANE_RIGHT, FASTER, SLOWER = range(5)
