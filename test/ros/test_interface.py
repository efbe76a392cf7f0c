"""The node's declared interface: the generated YAML and README tables, validation, topics."""
import math
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest
import yaml

from ihoi_ros.interface import (DOC_TABLES, OUTPUT_TOPICS, PARAMETERS, NodeSettings,
                                camera_info_topic_for, parameter_problem, parameters_yaml,
                                readme_block, readme_table_span, with_readme_tables)

REPO = Path(__file__).resolve().parents[2]


def test_committed_yaml_is_the_generated_one():
    committed = (REPO / 'config' / 'ihoi.yaml').read_text()
    assert committed == parameters_yaml(), \
        'config/ihoi.yaml is stale: python -m ihoi_ros.interface --yaml > config/ihoi.yaml'
    listed = yaml.safe_load(committed)['ihoi_node']['ros__parameters']
    defaults = NodeSettings()
    assert listed == {item.name: getattr(defaults, item.name) for item in fields(NodeSettings)}
    assert all(type(listed[spec.name]) is spec.type for spec in PARAMETERS)  # 0.0 stays a float


@pytest.mark.parametrize('path, table', [(path, table) for path, tables in DOC_TABLES.items()
                                         for table in tables])
def test_doc_tables_are_the_generated_ones(path, table):
    text = (REPO / path).read_text()
    span = readme_table_span(text, table)
    assert span is not None, f'{path} has no <!-- {table}:begin --> / <!-- {table}:end --> markers'
    assert text[span[0]:span[1]] == readme_block(table), \
        f'{path}: {table} table is stale: python -m ihoi_ros.interface --readme {path}'


def test_readme_tables_are_replaced_between_the_markers_only():
    text = ('# Title\n<!-- topics:begin -->\nold\n<!-- topics:end -->\nmiddle\n'
            '<!-- parameters:begin -->\n<!-- parameters:end -->\nend\n')
    new = with_readme_tables(text)
    assert new.startswith('# Title\n<!-- topics:begin -->\n\n| topic |')
    assert '\n\n<!-- topics:end -->\nmiddle\n<!-- parameters:begin -->\n\n| parameter |' in new
    assert new.endswith('.md).\n\n<!-- parameters:end -->\nend\n') and 'old' not in new
    assert with_readme_tables(new) == new


def test_the_command_prints_the_yaml():
    printed = subprocess.run([sys.executable, '-m', 'ihoi_ros.interface', '--yaml'], cwd=REPO,
                             capture_output=True, text=True, check=True).stdout
    assert printed == parameters_yaml()


def test_descriptions_hold_no_measured_figures():
    for spec in PARAMETERS:
        assert spec.description and '%' not in spec.description, spec.name
        assert not any(unit in spec.description for unit in (' ms', 'about ')), spec.name


@pytest.mark.parametrize('name, value, problem', [
    ('hand', 'both', 'must be one of all, largest, right, left'),
    ('qos', 'fast', 'must be one of auto, reliable, best_effort'),
    ('mesh_resolution', 48, 'must be one of 16, 32, 64, 128'),
    ('max_hands', 5, 'must be in [1, 4]'),
    ('fx', -1.0, 'must be in [0.0, 100000.0]'),
    ('fx', math.nan, 'must be a number, got NaN'),
    ('image_topic', 'bad topic', 'invalid topic name'),
    ('image_topic', '', 'invalid topic name'),
    ('camera_info_topic', 'bad topic', 'invalid topic name'),
    ('checkpoint', '/nonexistent/weights.pt', 'checkpoint not found'),
])
def test_parameter_problem_names_it(name, value, problem):
    assert problem in parameter_problem(name, value)


@pytest.mark.parametrize('name, value', [
    ('hand', 'left'), ('qos', 'auto'), ('mesh_resolution', 128), ('max_hands', 4), ('fx', 0.0),
    ('camera_info_topic', ''), ('camera_info_topic', 'none'), ('camera_info_topic', '/a/info'),
    ('checkpoint', 'none'), ('use_sim_time', True)])
def test_parameter_problem_accepts(name, value):
    assert parameter_problem(name, value) == ''


def test_every_default_is_accepted():
    assert {spec.name: parameter_problem(spec.name, spec.default) for spec in PARAMETERS} == \
        {spec.name: '' for spec in PARAMETERS}


def test_camera_info_topic_is_beside_the_image_topic():
    assert camera_info_topic_for('/cam/color/image_raw') == '/cam/color/camera_info'
    assert camera_info_topic_for('/cam/image_raw/compressed') == '/cam/camera_info'
    assert camera_info_topic_for('/image') == '/camera_info'
    assert camera_info_topic_for('/robot/image') == '/robot/camera_info'


def test_output_topics_carry_result_messages_fields_in_publishing_order():
    from ihoi_ros.bag_play import message_class
    from ihoi_ros.result_messages import ResultMessages
    names = {item.name for item in fields(ResultMessages)}
    for topic in OUTPUT_TOPICS:
        assert topic.field in names and (not topic.others or topic.others in names), topic.name
        assert message_class(topic.msgtype) is not None, topic.msgtype
    assert len({topic.name for topic in OUTPUT_TOPICS}) == len(OUTPUT_TOPICS)
    messages = ResultMessages(None, None, None, b'hand 0', b'object 0', None,
                              other_hand_markers=[b'hand 1', b'hand 2'])
    by_name = {topic.name: topic.messages_in(messages) for topic in OUTPUT_TOPICS}
    assert by_name['hand_mesh'] == [b'hand 1', b'hand 2', b'hand 0']  # id 0 last
    assert by_name['object_mesh'] == [b'object 0']
    assert by_name['hand_joint_states'] == [] and by_name['debug_image'] == []
