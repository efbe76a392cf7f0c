"""Ctrl-C at any moment of the node's life exits cleanly: no traceback, exit code 0, promptly.

The node runs as a program (`python -m ihoi_ros.node`), interrupted at fixed delays that fall
in its imports (about 1.5 s of torch, rclpy and MediaPipe) and its construction, and once it
listens (spin).
"""
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DOMAIN_ID = 50 + os.getpid() % 50
EXIT_WITHIN_S = 10.0  # generous: 2 shared cores; the node itself allows 2 s for its worker


def run_and_interrupt(delay_s: float, *ros_args: str, after: str = '') -> tuple[int, str, float]:
    """Start the node, send SIGINT `delay_s` after the start (or after a line containing
    `after` was printed) -> (exit code, output, seconds from SIGINT to exit)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get('PYTHONPATH', ''),
               PYTHONUNBUFFERED='1')
    process = subprocess.Popen([sys.executable, '-m', 'ihoi_ros.node', '--ros-args', *ros_args],
                               cwd=REPO, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    output = []
    reader = threading.Thread(target=lambda: output.extend(process.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + 90.0
    while after and not any(after in line for line in output) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(delay_s)
    interrupted_s = time.monotonic()
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=60.0)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
    seconds = time.monotonic() - interrupted_s
    reader.join(timeout=5.0)
    return process.returncode, ''.join(output), seconds


@pytest.mark.parametrize('delay_s', [0.2, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
def test_sigint_at_any_moment_exits_0_without_a_traceback(delay_s):
    returncode, output, seconds = run_and_interrupt(delay_s, '-p', 'checkpoint:=none')
    assert 'Traceback' not in output, output
    assert returncode == 0, output
    assert seconds < EXIT_WITHIN_S, output


@pytest.mark.parametrize('delay_s,after', [(2.5, ''), (0.5, 'listening on')])
def test_sigint_with_the_default_checkpoint_exits_0_without_a_traceback(delay_s, after):
    returncode, output, seconds = run_and_interrupt(delay_s, after=after)
    assert 'Traceback' not in output, output
    assert returncode == 0, output
    assert seconds < EXIT_WITHIN_S, output
    assert after in output
