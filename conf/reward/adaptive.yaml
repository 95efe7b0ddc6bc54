# SafeLane's adaptive safety reward (AdaptiveSafetyReward's arguments; weights are magnitudes >= 0).
kind: safety                # AdaptiveSafetyReward (safelane.env.REWARDS)
name: adaptive              # the preset's label in reports
progress_weight: 1.0        # R_progress: forward speed mapped from speed_range to [0, 1]
speed_range: [20.0, 30.0]   # [m/s]
right_lane_weight: 0.0      #   + this x lane (0 leftmost, 1 rightmost), as highway-env's right_lane_reward
collision_penalty: 5.0      # R_safety: a collision
ttc_weight: 1.0             #   time-to-collision below its threshold
headway_weight: 0.5         #   time headway below its threshold (tailgating)
cut_in_weight: 1.0          #   a lane change with a short rear TTC in the new lane
boundary_weight: 1.0        #   a lane change requested past a road edge (or the body over it)
penalty_density_gain: 1.0   #   risk penalties x (1 + gain * density / reference_density)
proximity_scaling: true     #   graded by how far below the threshold (false: fixed penalty)
ttc_threshold: 2.0          # [s] base thresholds ...
headway_threshold: 1.0      # [s]
threshold_density_gain: 0.5 # ... x (1 + gain * density / reference_density
threshold_speed_gain: 1.0   #        + gain * max(speed - reference_speed, 0) / reference_speed)
reference_density: 15.0     # [vehicles / km / lane]
reference_speed: 25.0       # [m/s]
lane_change_weight: 0.1     # R_comfort: a lane change ...
repeat_lane_change_weight: 2.0  # ... up to (1 + this) x when it follows the previous one
lane_change_window: 5       # [steps] within this many steps
speed_change_weight: 0.1    # R_efficiency (fuel): |speed change| / speed_change_scale
speed_change_scale: 5.0     # [m/s]
