"""Start ihoi_node with config/ihoi.yaml (needs a ROS 2 install with launch_ros).

ros2 launch ihoi_ros ihoi.launch.py image:=/camera/color/image_raw
    CameraInfo then comes from /camera/color/camera_info (the image topic's namespace, as
    image_transport does); camera_info:=/other/camera_info names another one, 'none' none.
ros2 launch ihoi_ros ihoi.launch.py image:=/camera/color/image_raw qos:=reliable
    qos: auto (default: as the image publisher), reliable or best_effort.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    params_file = os.path.join(get_package_share_directory('ihoi_ros'), 'config', 'ihoi.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('image', default_value='image',
                              description='sensor_msgs/Image topic to read'),
        DeclareLaunchArgument('camera_info', default_value='',
                              description="sensor_msgs/CameraInfo topic; '' = <image "
                                          "namespace>/camera_info, 'none' = no CameraInfo"),
        DeclareLaunchArgument('qos', default_value='auto',
                              description='input reliability: auto, reliable or best_effort'),
        DeclareLaunchArgument('params_file', default_value=params_file,
                              description='YAML file with the ihoi_node parameters'),
        Node(
            package='ihoi_ros',
            executable='ihoi_node',
            name='ihoi_node',
            output='screen',
            parameters=[LaunchConfiguration('params_file'),
                        {name: ParameterValue(LaunchConfiguration(argument), value_type=str)
                         for name, argument in (('camera_info_topic', 'camera_info'),
                                                ('qos', 'qos'))}],  # str: '' stays ''
            remappings=[('image', LaunchConfiguration('image'))],
        ),
    ])
