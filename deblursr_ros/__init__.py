"""The ROS 2 face of DeblurSR. Importing this package never imports rclpy: only the node and the
publishing tools do. ``EventDecoder`` turns event messages into ``EVENT_DTYPE`` arrays."""

from __future__ import annotations

from deblursr_ros.decoders import EventDecoder

__all__ = ['EventDecoder']
