"""The models, pure and SUMO-free: the FollowerStopper and the other laws, the pedal
controller and PIDs, the haptic pedal, the driver, the powertrain, the chain."""
