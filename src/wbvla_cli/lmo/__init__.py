"""The loco-manipulation-oriented (LMO) lower-body controller: environment, rewards, curriculum, training, export.

Paper: Section 3.2 and Appendix A.2. Modules: :mod:`.commands` (discrete command interface and reference
shaping), :mod:`.arm_motion` (arm disturbance generators and clip files), :mod:`.rewards` (one function per
reward term), :mod:`.config` (typed configs and the controller registry), :mod:`.env` (the rsl-rl ``VecEnv``),
:mod:`.symmetry` (mirror augmentation), :mod:`.train` (PPO through rsl-rl's runner), :mod:`.export`
(ONNX, TorchScript and the sidecar a robot-side runner reads).
"""
