"""Start ihoi_node with config/ihoi.yaml (needs a ROS 2 install with launch_ros).

ros2 launch ihoi_ros ihoi.launch.py image:=/camera/image_raw camera_info:=/camera/camera_info
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    params_file = os.path.join(get_package_share_directory('ihoi_ros'), 'config', 'ihoi.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('image', default_value='image',
                              description='sensor_msgs/Image topic to read'),
        DeclareLaunchArgument('camera_info', default_value='camera_info',
                              description='sensor_msgs/CameraInfo topic of that camera'),
        DeclareLaunchArgument('params_file', default_value=params_file,
                              description='YAML file with the ihoi_node parameters'),
        Node(
            package='ihoi_ros',
            executable='ihoi_node',
            name='ihoi_node',
            output='screen',
            parameters=[LaunchConfiguration('params_file')],
            remappings=[('image', LaunchConfiguration('image')),
                        ('camera_info', LaunchConfiguration('camera_info'))],
        ),
    ])
