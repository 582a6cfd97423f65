"""``wbvla serve``: the VLA policy server and the robot side, over ZeroMQ (paper App. C: the VLA on a
workstation at about 10 Hz, the RL policy onboard at 50 Hz).

The modules the robot side imports (:mod:`robot`, :mod:`lmo_robot`, :mod:`client`, :mod:`wire`, :mod:`layout`)
need numpy, pyzmq and msgpack (and onnxruntime for the LMO policy) only: no torch, no MuJoCo, as an onboard
computer would run them.
"""
