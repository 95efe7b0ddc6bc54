# SafetyShield (safelane/transforms/shield.py): masks a lane change into a short gap or off the
# road, and FASTER (meta actions) behind a close leader; keep-lane is never masked.
kind: ttc   # safelane.transforms.SafetyShield (safelane.registry.SHIELDS)
min_front_ttc: 3.0      # [s] the target lane's leader (a car alongside counts, TTC 0)
min_front_headway: 0.5  # [s] gap to that leader over the ego's speed
min_rear_ttc: 3.0       # [s] the target lane's follower
min_rear_headway: 0.5   # [s] gap to the follower over its speed
min_faster_ttc: 4.0     # [s] FASTER needs this TTC to the leader in the ego's lane (meta actions)
merge_lookahead: 0.0    # [s] > 0: a car whose lateral speed takes it into the target lane within this counts there
merge_alongside: 0.0    # [m] > 0: a car this close to the ego along the road also counts in the lanes beside its own (it may change lane in the same step)
merge_closing: 0.0      # [m] > 0: so does a car within this distance that closes on the ego faster than the TTC checks allow
