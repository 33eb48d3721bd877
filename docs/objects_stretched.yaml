# The training boxes and the cylinder, each with one size parameter 1.5 times the catalogue's
# (the axes that symmetry leaves distinct); mass 0.4 kg, the centre of the paper's U(0.3, 0.5)
# (randomisation draws a user object's mass within +-25 % of it). Size randomisation for a catcher
# pass (docs/results.md); the unseen objects stay out of it.
# The privileged experts hand these 11 over in 80-100 % (`dydex eval --experts --objects
# docs/objects_stretched.yaml --episodes 20 --envs-per-object 10 --seed 5`). Left out, under 80 %:
#   cuboid_a_sz box [0.05, 0.05, 0.15] 65 %, cuboid_b_sz box [0.04, 0.06, 0.18] 20 %,
#   cylinder_sh cylinder [0.03, 0.15] 75 %.
objects:
  - {name: cube_sx, shape: box, size: [0.09, 0.06, 0.06], mass: 0.4}
  - {name: cube_sz, shape: box, size: [0.06, 0.06, 0.09], mass: 0.4}
  - {name: big_cube_sx, shape: box, size: [0.12, 0.08, 0.08], mass: 0.4}
  - {name: big_cube_sz, shape: box, size: [0.08, 0.08, 0.12], mass: 0.4}
  - {name: cuboid_a_sx, shape: box, size: [0.075, 0.05, 0.10], mass: 0.4}
  - {name: cuboid_b_sx, shape: box, size: [0.06, 0.06, 0.12], mass: 0.4}
  - {name: cuboid_b_sy, shape: box, size: [0.04, 0.09, 0.12], mass: 0.4}
  - {name: cuboid_c_sx, shape: box, size: [0.045, 0.08, 0.10], mass: 0.4}
  - {name: cuboid_c_sy, shape: box, size: [0.03, 0.12, 0.10], mass: 0.4}
  - {name: cuboid_c_sz, shape: box, size: [0.03, 0.08, 0.15], mass: 0.4}
  - {name: cylinder_sr, shape: cylinder, size: [0.045, 0.10], mass: 0.4}
