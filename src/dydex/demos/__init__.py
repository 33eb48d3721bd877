"""Human demonstrations (paper §III-B): a scripted human-like thrower and teleoperation, recorded
into a versioned HDF5 dataset that trains the human policy and the vision encoder.

Modules: `trajectory` (minimum jerk, ballistics, closest approach), `kinematics` (hand-point IK),
`scripted` (the thrower) and `rehearsal` (its forward model), `teleop` (devices and recorder),
`episodes` / `evaluate` (episode cutting, throw accuracy), `dataset` (schema, writer, reader),
`record` (`dydex demos record`), `figure` (trajectory plots).
"""
