"""Large images from another process reach `python -m ihoi_ros.node`; the losses are counted.

The publisher of each case runs in its own process, as a camera driver would; the node's
counters come from its /diagnostics totals (see ihoi_ros/transport_check.py).
"""
import os
import runpy
import sys
import types
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

from ihoi_ros.transport_check import Case, large_data_profile, run_cases

DOMAIN_ID = 50 + os.getpid() % 50
LAUNCH_FILE = Path(__file__).resolve().parents[2] / 'launch' / 'ihoi.launch.py'


@pytest.fixture(scope='module')
def outcomes():
    """Best-effort 1280x720 with the large-data profile in the publisher, 1920x1080 without it
    (Fast DDS defaults lose most such frames), 1280x720 jpeg without it, and a reliable
    1920x1080 publisher without it to the node's default qos (auto)."""
    cases = [Case(1280, 720, 'best_effort', profile=True, frames=20),
             Case(1920, 1080, 'best_effort', profile=False, frames=20),
             Case(1280, 720, 'best_effort', profile=False, transport='compressed', frames=20),
             Case(1920, 1080, 'reliable', node='auto', profile=False, frames=20)]
    return run_cases(cases, node_profile=large_data_profile(), domain_id=DOMAIN_ID)


def test_the_profile_has_a_32_mb_shared_memory_segment():
    namespace = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ElementTree.parse(large_data_profile()).getroot()
    shm = [t for t in root.iterfind('.//f:transport_descriptor', namespace)
           if t.findtext('f:type', namespaces=namespace) == 'SHM']
    assert [int(t.findtext('f:segment_size', namespaces=namespace)) for t in shm] == [1 << 25]
    assert root.find('.//f:participant', namespace).get('is_default_profile') == 'true'


def test_a_best_effort_720p_publisher_with_the_profile_reaches_the_node(outcomes):
    outcome = outcomes[0]
    assert not outcome.error, outcome.error
    assert outcome.accounted >= 0.9, outcome  # processed or dropped by the node's queue
    assert outcome.received == outcome.processed + outcome.dropped
    # every processed frame's ~/object_mesh came back and was timed
    assert outcome.answered == outcome.processed and 0 < outcome.latency_ms_median < 10_000


def test_a_best_effort_720p_jpeg_stream_reaches_the_node_without_the_profile(outcomes):
    outcome = outcomes[2]
    assert not outcome.error, outcome.error
    assert outcome.accounted >= 0.9, outcome  # a jpeg frame fits the default segment


def test_a_reliable_1080p_publisher_reaches_the_default_qos_without_the_profile(outcomes):
    outcome = outcomes[3]
    assert not outcome.error, outcome.error
    assert outcome.lost_unseen == 0 and outcome.accounted >= 0.9, outcome


def test_frames_lost_in_transport_show_as_message_lost_events(outcomes):
    outcome = outcomes[1]
    assert not outcome.error, outcome.error
    if outcome.lost_unseen < 3:
        pytest.skip(f'Fast DDS defaults lost only {outcome.lost_unseen} of 20 frames this time')
    # A loss is reported when a later frame arrives: the ones after the last received are not.
    assert 1 <= outcome.lost_events <= outcome.lost_unseen, outcome


class _Recorded:
    """Stands in for a launch class: keeps its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def test_the_launch_file_passes_its_profile_to_the_node_only_when_given(monkeypatch):
    """The launch file run with stand-ins for launch and launch_ros (not installed here)."""
    given = {}

    class LaunchConfiguration(_Recorded):
        def perform(self, context):
            return given[self.args[0]]

    modules = {'launch': {'LaunchDescription': _Recorded},
               'launch.actions': {'DeclareLaunchArgument': _Recorded,
                                  'OpaqueFunction': _Recorded},
               'launch.substitutions': {'EnvironmentVariable': _Recorded,
                                        'LaunchConfiguration': LaunchConfiguration},
               'launch_ros': {}, 'launch_ros.actions': {'Node': _Recorded},
               'launch_ros.parameter_descriptions': {'ParameterValue': _Recorded},
               'ament_index_python.packages': {'get_package_share_directory':
                                               lambda package: f'/share/{package}'}}
    for name, attributes in modules.items():
        monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(**attributes))
    description = runpy.run_path(str(LAUNCH_FILE))['generate_launch_description']()
    actions = description.args[0]
    argument = next(a for a in actions if a.args and a.args[0] == 'fastdds_profile')
    default = argument.kwargs['default_value']
    assert default.args[0] == 'FASTRTPS_DEFAULT_PROFILES_FILE'
    assert default.kwargs['default_value'] == '/share/ihoi_ros/config/fastdds_large_data.xml'
    assert (LAUNCH_FILE.parents[1] / 'config' / 'fastdds_large_data.xml').is_file()
    make_node = next(a for a in actions if 'function' in a.kwargs).kwargs['function']
    for profile, env in (('/p.xml', {'FASTRTPS_DEFAULT_PROFILES_FILE': '/p.xml'}), ('', {})):
        given['fastdds_profile'] = profile
        given['params_file'] = '/share/ihoi_ros/config/ihoi.yaml'
        [node] = make_node(context=None)
        assert node.kwargs['additional_env'] == env
