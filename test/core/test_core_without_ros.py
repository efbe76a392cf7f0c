"""ihoi_core must import and run with no ROS at all (STYLE.md: the core never imports ROS)."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

_SCRIPT = '''
import importlib, pkgutil, sys
class BlockRos:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('rclpy', 'rosbags') or name.split('.')[0].endswith('_msgs'):
            raise ImportError('ROS is blocked in this test: ' + name)
sys.meta_path.insert(0, BlockRos())
import ihoi_core
names = [m.name for m in pkgutil.walk_packages(ihoi_core.__path__, 'ihoi_core.')]
for name in names:
    importlib.import_module(name)
print(len(names))
'''


def test_every_core_module_imports_without_ros():
    out = subprocess.run([sys.executable, '-c', _SCRIPT], cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert int(out.stdout.strip().splitlines()[-1]) > 30
