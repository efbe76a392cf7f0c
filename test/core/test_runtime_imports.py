"""The runtime never loads the research rooms: after the node has run one real frame (shipped
weights, MediaPipe), no module of ihoi_core.data, .training or .evaluation is loaded, and none of
the research-only dependencies (pybullet, Embree, libigl, fast-simplification); and the `ihoi`
command starts without those dependencies (a runtime install has no extras)."""
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ROOMS = ('ihoi_core.data', 'ihoi_core.training', 'ihoi_core.evaluation')
# The extras' packages: research (data, eval) and `ihoi batch` (ray, pyarrow).
RESEARCH_PACKAGES = ('pybullet', 'embreex', 'embree', 'pyembree', 'igl', 'fast_simplification',
                     'ray', 'pyarrow')

# In a fresh interpreter: the node with its default parameters, one image of the shipped sample
# through ROS (a probe publishes it, an in-process executor spins both), then sys.modules.
_SCRIPT = '''
import sys, time
import numpy as np, rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image
from visualization_msgs.msg import Marker
from ihoi_core.image_io import read_image_rgb
from ihoi_ros.node import IhoiNode

research = tuple(sys.argv[1].split(','))
context = rclpy.Context()
rclpy.init(context=context, domain_id=int(sys.argv[2]))
node = IhoiNode(context=context)
probe = rclpy.create_node('probe', context=context)
objects = []
probe.create_subscription(Marker, '/ihoi_node/object_mesh', objects.append, QoSProfile(depth=5))
publisher = probe.create_publisher(Image, 'image', QoSProfile(depth=5))
executor = SingleThreadedExecutor(context=context)
executor.add_node(node)
executor.add_node(probe)
rgb = read_image_rgb(sys.argv[3])
message = Image(height=rgb.shape[0], width=rgb.shape[1], encoding='rgb8',
                step=rgb.shape[1] * 3, data=rgb.tobytes())
deadline = time.monotonic() + 120.0
while not publisher.get_subscription_count() and time.monotonic() < deadline:
    executor.spin_once(timeout_sec=0.05)
publisher.publish(message)
while not objects and time.monotonic() < deadline:
    executor.spin_once(timeout_sec=0.05)
node.destroy_node()
rclpy.try_shutdown(context=context)
print('object_mesh', ','.join(str(m.action) + ':' + str(len(m.points)) for m in objects))
loaded = sorted(n for n in sys.modules if any(n == r or n.startswith(r + '.') for r in research))
print('research', ','.join(loaded))
'''


def test_one_frame_through_the_node_loads_no_research_module():
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONPATH': str(REPO),
           'GLOG_minloglevel': '2', 'TF_CPP_MIN_LOG_LEVEL': '2'}
    domain_id = 100 + (os.getpid() + 37) % 100
    sample = REPO / 'ihoi_core' / 'assets' / 'sample_hand.png'
    out = subprocess.run([sys.executable, '-c', _SCRIPT, ','.join(ROOMS + RESEARCH_PACKAGES),
                          str(domain_id), str(sample)], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = dict(line.split(' ', 1) for line in out.stdout.splitlines()
                 if line.startswith(('object_mesh ', 'research ')))
    # The frame went all the way: an object mesh was published (ADD with triangles).
    action, points = lines['object_mesh'].split(',')[0].split(':')
    assert int(action) == 0 and int(points) > 0, lines['object_mesh']
    assert lines['research'] == '', f"loaded by the runtime: {lines['research']}"


def test_the_ihoi_command_starts_without_the_research_packages():
    """A runtime install (requirements.txt, no extras) has none of them: the CLI must not need
    them to start."""
    script = f'''
import sys
class Absent:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {RESEARCH_PACKAGES!r}:
            raise ImportError('not installed in this test: ' + name)
sys.meta_path.insert(0, Absent())
from ihoi_ros.cli import main
main(['--help'])
'''
    out = subprocess.run([sys.executable, '-c', script], cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert 'reconstruct' in out.stdout and 'bag' in out.stdout
