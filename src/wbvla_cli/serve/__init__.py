"""``wbvla serve``: the VLA policy server and the robot side, over ZeroMQ (paper App. C: the VLA on a
workstation at about 10 Hz, the RL policy onboard at 50 Hz).

The modules the robot side imports (:mod:`wire`, :mod:`client`, :mod:`watchdog`) need numpy, pyzmq and msgpack
only: no torch, no MuJoCo, as an onboard computer would run them.
"""
