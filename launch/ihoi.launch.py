"""Start ihoi_node with config/ihoi.yaml (needs a ROS 2 install with launch_ros).

ros2 launch ihoi_ros ihoi.launch.py image:=/camera/color/image_raw
    CameraInfo then comes from /camera/color/camera_info (the image topic's namespace, as
    image_transport does); camera_info:=/other/camera_info names another one, 'none' none.
ros2 launch ihoi_ros ihoi.launch.py image:=/camera/color/image_raw qos:=reliable
    qos: auto (default: as the image publisher), reliable or best_effort.

The node's process loads config/fastdds_large_data.xml (Fast DDS, 32 MB shared memory), so its
large topics (~/debug_image) reach other processes: fastdds_profile:=FILE for another profile
(default: $FASTRTPS_DEFAULT_PROFILES_FILE when set), fastdds_profile:='' for Fast DDS defaults.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import EnvironmentVariable, LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'  # read by Fast DDS when the node starts


def _node(context):
    profile = LaunchConfiguration('fastdds_profile').perform(context)
    return [Node(
        package='ihoi_ros',
        executable='ihoi_node',
        name='ihoi_node',
        output='screen',
        parameters=[LaunchConfiguration('params_file'),
                    {name: ParameterValue(LaunchConfiguration(argument), value_type=str)
                     for name, argument in (('camera_info_topic', 'camera_info'),
                                            ('qos', 'qos'),
                                            ('image_transport', 'image_transport'))}],
        remappings=[('image', LaunchConfiguration('image'))],
        additional_env={PROFILE_ENV: profile} if profile else {},
    )]


def generate_launch_description():
    share = get_package_share_directory('ihoi_ros')
    return LaunchDescription([
        DeclareLaunchArgument('image', default_value='image',
                              description='sensor_msgs/Image topic to read'),
        DeclareLaunchArgument('camera_info', default_value='',
                              description="sensor_msgs/CameraInfo topic; '' = <image "
                                          "namespace>/camera_info, 'none' = no CameraInfo"),
        DeclareLaunchArgument('qos', default_value='auto',
                              description='input reliability: auto, reliable or best_effort'),
        DeclareLaunchArgument('image_transport', default_value='raw',
                              description='raw (Image) or compressed (CompressedImage on '
                                          '<image>/compressed)'),
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(share, 'config', 'ihoi.yaml'),
                              description='YAML file with the ihoi_node parameters'),
        DeclareLaunchArgument('fastdds_profile', default_value=EnvironmentVariable(
                                  PROFILE_ENV, default_value=os.path.join(
                                      share, 'config', 'fastdds_large_data.xml')),
                              description="Fast DDS XML profile of the node's process (default: "
                                          f'${PROFILE_ENV} if set, else the shipped one); '
                                          "'' = Fast DDS defaults"),
        OpaqueFunction(function=_node),
    ])
