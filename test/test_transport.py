"""Large images from another process reach `python -m ihoi_ros.node`; the losses are counted.

The publisher of each case runs in its own process, as a camera driver would; the node's
counters come from its /diagnostics totals (see ihoi_ros/transport_check.py).
"""
import os
import xml.etree.ElementTree as ElementTree

import pytest

from ihoi_ros.transport_check import Case, large_data_profile, run_cases

DOMAIN_ID = 50 + os.getpid() % 50


@pytest.fixture(scope='module')
def outcomes():
    """Best-effort 1280x720 with the large-data profile in the publisher, then 1920x1080
    without it (Fast DDS defaults lose most such frames), against one node."""
    cases = [Case(1280, 720, 'best_effort', profile=True, frames=20),
             Case(1920, 1080, 'best_effort', profile=False, frames=20)]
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


def test_frames_lost_in_transport_show_as_message_lost_events(outcomes):
    outcome = outcomes[1]
    assert not outcome.error, outcome.error
    if outcome.lost_unseen < 3:
        pytest.skip(f'Fast DDS defaults lost only {outcome.lost_unseen} of 20 frames this time')
    # A loss is reported when a later frame arrives: the ones after the last received are not.
    assert 1 <= outcome.lost_events <= outcome.lost_unseen, outcome
