# No action shield. A shield is a transform that writes an action mask (``action_mask_key``): a
# file here names its registered class (``kind``, safelane.registry.SHIELDS) and its arguments;
# the env appends it after the safety features and the Q-value actor, exploration and loss respect
# its mask.
kind: none
