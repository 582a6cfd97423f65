"""Robots: typed specs (:mod:`.spec`), the registry (:mod:`.registry`) and model building (:mod:`.model`)."""

from wbvla_cli.robots.registry import get, names
from wbvla_cli.robots.spec import CameraSpec, JointGains, RobotSpec

__all__ = ["CameraSpec", "JointGains", "RobotSpec", "get", "names"]
