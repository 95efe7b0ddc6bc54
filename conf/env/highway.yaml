# highway-v0 with highway-env's defaults; the paper's 3 lateral actions.
id: highway-v0
lanes_count: 4
vehicles_count: 50
vehicles_density: 1.0
duration: 40            # [s]
policy_frequency: 1     # [Hz] decisions per second
simulation_frequency: 15  # [Hz]
actions: lateral        # lateral: 3 actions (left, keep lane, right); meta: highway-env's 5 meta-actions
longitudinal: auto      # the ego's speed: idm (IDM brakes for leaders; the agent decides lanes), fixed
                        # (the paper's constant target speed; meta: the agent's FASTER/SLOWER);
                        # auto: idm with lateral actions, fixed with meta
idm_target_speed: 30.0  # [m/s] IDM's desired speed, with longitudinal idm
idm_time_gap: null      # [s] the IDM ego's time gap; null: highway-env's 1.5 s (the traffic's)
idm_acceleration_exponent: null  # the IDM ego's exponent (DELTA: higher keeps accelerating nearer its
                        # desired speed); null: highway-env's 4 (the traffic's: 3.5-4.5)
num_envs: 1             # training collects from this many simulations at once (one process, their roads
                        # stepped as one array program: safelane.sim.traffic);
                        # evaluation always runs one
fast_sim: true          # SafeLane's accelerated simulation, bit-identical to highway-env's (false: stock)
observation_vehicles: 10  # rows of the Kinematics observation (ego first)
observation_scales:     # NormalizeKinematics arguments: the network's input units, the same on any lanes_count
  x_scale: 100.0           # [m] longitudinal offsets
  y_scale: 16.0            # [m] lateral positions and offsets (four 4 m lanes; further is clipped to 1)
  speed_scale: 40.0        # [m/s] vx and vy
features:               # SafetyFeatures arguments
  perception_range: 100.0  # [m] gap reported when there is no vehicle
  ttc_horizon: 10.0        # [s] cap of time-to-collision
  headway_horizon: 10.0    # [s] cap of time headway
  density_radius: 50.0     # [m] half-length of the window counted for traffic density
