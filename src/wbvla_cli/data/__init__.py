"""Egocentric and manipulation data: the clip store, video ingestion, ego-motion labelling, synthetic
generators and AgiBot World import (the `wbvla collect-ego` stage)."""

import os

# FFmpeg and OpenCV would print a warning per damaged packet; a bad input is reported in one line instead
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
