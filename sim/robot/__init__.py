"""The simulated iCub: the robot in PyBullet (:mod:`~sim.robot.icub`), its arm IK
(:mod:`~sim.robot.ik`), reachable workspace (:mod:`~sim.robot.workspace`) and calibration
(:mod:`~sim.robot.frames`), the Cartesian controller (:mod:`~sim.robot.controller`), the
scene (:mod:`~sim.robot.scene`), the outcome rules (:mod:`~sim.robot.outcome`) and the
pipeline embodied (:mod:`~sim.robot.embodiment`). Named numbers live in
:mod:`~sim.robot.config`."""
