"""Dynamic simulation of a walking pattern in MuJoCo: does the robot walk it, drift off the plan, or fall?

* :mod:`~engine.simulation.meshes`: meshes MuJoCo can read (COLLADA converted once, cached).
* :mod:`~engine.simulation.servo`: PD gains per joint from a robot's stated figures.
* :mod:`~engine.simulation.model`: a registry robot as a MuJoCo model (free root, sole boxes,
  ground, servos), joints matched to pinocchio's by name.
* :mod:`~engine.simulation.feedforward`: inverse-dynamics torques of the planned motion.
* :mod:`~engine.simulation.contact`: the ground reaction wrench and its centre of pressure.
* :mod:`~engine.simulation.verdict`: the fall criteria and plan following: walked, drifted or fell.
* :mod:`~engine.simulation.run`: settle, track, measure, and the verdict.
* :mod:`~engine.simulation.pipeline`: the pattern's ``simulation`` part.
"""
