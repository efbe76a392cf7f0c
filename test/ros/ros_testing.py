"""Constants the ROS tests share (the fixtures are in conftest.py)."""
import os

DOMAIN_ID = 100 + os.getpid() % 100  # per test process, so parallel runs do not cross-talk
