"""ROS 2 shell around ihoi_core: message conversion at the edge and the perception node."""
import os
import signal
import sys

_interrupts: list[int] = []  # signal numbers received; a list, so the handler takes no lock


def note_interrupt(signum, frame):
    """Ctrl-C while the node starts: remembered, acted on between its steps (ihoi_ros.node.main).

    Raising here instead lands at any bytecode, also inside imports that C extensions run, which
    print and swallow the exception or leave Python to exit by SIGINT.
    """
    _interrupts.append(signum)


def interrupt_requested() -> bool:
    return bool(_interrupts)


# The node's imports (torch, rclpy, MediaPipe) take about 1.5 s before its main() runs; only when
# this package is imported to run the node, so importers keep Python's KeyboardInterrupt.
def _runs_the_node() -> bool:
    """Whether this process is `ihoi_node` or `python [...] -m ihoi_ros.node`."""
    argv = getattr(sys, 'orig_argv', [])
    return os.path.basename(sys.argv[0]) == 'ihoi_node' or any(
        flag == '-m' and module == 'ihoi_ros.node' for flag, module in zip(argv, argv[1:]))


if _runs_the_node():
    signal.signal(signal.SIGINT, note_interrupt)
