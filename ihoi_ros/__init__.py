"""ROS 2 shell around ihoi_core: message conversion at the edge and the perception node."""
import os
import signal
import sys


def _exit_quietly(signum, frame):
    """Ctrl-C while the node program still imports its modules: exit 0, no traceback."""
    raise SystemExit(0)


# The node's imports (torch, rclpy, MediaPipe) take about 1.5 s before its main() can catch a
# Ctrl-C; only when this package is imported to run the node, so importers keep Python's
# KeyboardInterrupt. ihoi_ros.node.main() puts the default handler back.
def _runs_the_node() -> bool:
    """Whether this process is `ihoi_node` or `python [...] -m ihoi_ros.node`."""
    argv = getattr(sys, 'orig_argv', [])
    return os.path.basename(sys.argv[0]) == 'ihoi_node' or any(
        flag == '-m' and module == 'ihoi_ros.node' for flag, module in zip(argv, argv[1:]))


if _runs_the_node():
    signal.signal(signal.SIGINT, _exit_quietly)
