# Parameters of ihoi_node with their defaults. Generated from ihoi_ros/interface.py:
#   python -m ihoi_ros.interface --yaml > config/ihoi.yaml
# Use: ihoi_node --ros-args --params-file config/ihoi.yaml
ihoi_node:
  ros__parameters:
    # Input sensor_msgs/Image topic (rgb8, bgr8, rgba8, bgra8, mono8)
    image_topic: 'image'
    # Input CameraInfo topic; '' = <image topic's namespace>/camera_info, as image_transport does;
    # 'none' = use fx, fy, cx, cy. An unusable CameraInfo (k all zeros, NaN, focal length <= 0) is
    # ignored with a warning: the last good one stays
    camera_info_topic: ''
    # Input reliability: auto = as the image topic's publishers (reliable if all are, best-effort
    # until one is seen), reliable, or best_effort (one of auto, reliable, best_effort)
    qos: 'auto'
    # Which hands get an object: all (Marker id k = hand k; id 0 and the joint states are the
    # largest), or only the largest, the largest right or left (one of all, largest, right, left;
    # can change at runtime)
    hand: 'all'
    # Hands MediaPipe looks for per frame (1 to 4)
    max_hands: 2
    # MediaPipe's video mode: follow tracked hands between frames, detect only while fewer than
    # max_hands are tracked (frames in order)
    tracking: false
    # The operator's hand, wrist crease to middle fingertip, metres, for every hand instead of
    # MediaPipe's estimate; 0 = estimate (0 to 0.4)
    hand_length_m: 0.0
    # Focal length x, pixels, while no usable CameraInfo came; 0 = not given (one given focal
    # length serves both axes; none: the longer image side) (0 to 100000; can change at runtime)
    fx: 0.0
    # Focal length y, pixels (as fx) (0 to 100000; can change at runtime)
    fy: 0.0
    # Principal point x, pixels (as fx); 0 = the image centre (0 to 100000; can change at runtime)
    cx: 0.0
    # Principal point y, pixels (as fx); 0 = the image centre (0 to 100000; can change at runtime)
    cy: 0.0
    # Object model weights; '' = the shipped ones, 'none' = hands only
    checkpoint: ''
    # Finest marching-cubes grid of the object mesh, cells per side (one of 16, 32, 64, 128)
    mesh_resolution: 64
    # Refine the hand against the predicted object (a second object pass)
    refine: false
    # Adam steps of the refinement (1 to 200)
    refine_iterations: 6
    # Publish ~/debug_image (drawn only while something subscribes) (can change at runtime)
    publish_debug_image: true
    # Larger images are skipped with a warning (1 to 268435456)
    max_image_pixels: 16777216
    # Seconds between summaries on /diagnostics and in the log (0.5 to 600)
    diagnostics_period_s: 5.0
