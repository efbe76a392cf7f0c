"""The node's publish stage alone: message building, serialization and publishing of one frame,
with and without the debug image, interleaved in one process.

    python -m ihoi_ros.publish_bench [--image PNG] [--repeats 50]

One pipeline run on the image (one hand, its object) gives the result; then each repeat times
(a) result_messages + publish of every output topic, as the node's worker does, and (b) the
same with the overlay drawn and published on ~/debug_image. A subscriber on every topic (in
this process, not spun) makes the publishers serialize and send as they do when watched.
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--image', default='', help='default: the embedded 640x480 sample')
    parser.add_argument('--repeats', type=int, default=50)
    args = parser.parse_args(argv)

    import rclpy
    from rclpy.qos import QoSProfile
    from std_msgs.msg import Header

    from ihoi_core.bench import SAMPLE_IMAGE
    from ihoi_core.image_io import read_image_rgb
    from ihoi_core.overlay import draw_overlay
    from ihoi_core.settings import PipelineSettings, build_pipeline
    from ihoi_ros.bag_play import message_class
    from ihoi_ros.interface import OUTPUT_TOPICS
    from ihoi_ros.result_messages import result_messages

    image = read_image_rgb(args.image or str(SAMPLE_IMAGE))
    result = build_pipeline(PipelineSettings(hand='largest', max_hands=1))(image)
    header = Header(frame_id='camera')
    rclpy.init()
    node = rclpy.create_node('ihoi_publish_bench')
    publishers = {}
    for topic in OUTPUT_TOPICS:
        kind = message_class(topic.msgtype)
        publishers[topic.name] = node.create_publisher(kind, f'~/{topic.name}', QoSProfile(depth=5))
        node.create_subscription(kind, f'~/{topic.name}', lambda msg: None, QoSProfile(depth=5))
    time.sleep(1.0)  # discovery: matched before the first publish
    times = {'publish': [], 'overlay': [], 'publish with debug image': []}
    try:
        for repeat in range(args.repeats + 3):
            for with_debug in ((False, True) if repeat % 2 else (True, False)):
                start = time.perf_counter()
                overlay = draw_overlay(image, result) if with_debug else None
                drawn = time.perf_counter()
                messages = result_messages(header, result, overlay, 1)
                for topic in OUTPUT_TOPICS:
                    for message in topic.messages_in(messages):
                        publishers[topic.name].publish(message)
                end = time.perf_counter()
                if repeat < 3:
                    continue
                if with_debug:
                    times['overlay'].append((drawn - start) * 1e3)
                    times['publish with debug image'].append((end - start) * 1e3)
                else:
                    times['publish'].append((end - start) * 1e3)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(f'{image.shape[1]}x{image.shape[0]}, object mesh: {result.object_mesh is not None}, '
          f'{args.repeats} interleaved repeats')
    for name, values in times.items():
        print(f'{name:<26} median {np.median(values):6.1f} ms  p90 '
              f'{np.percentile(values, 90):6.1f} ms')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
