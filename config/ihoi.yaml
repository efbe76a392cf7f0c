# Parameters of ihoi_node with their defaults (see ihoi_ros/node.py, NodeSettings).
# Use: ihoi_node --ros-args --params-file config/ihoi.yaml
ihoi_node:
  ros__parameters:
    image_topic: image  # sensor_msgs/Image: rgb8, bgr8, rgba8, bgra8 or mono8
    image_transport: raw  # raw = Image; compressed = CompressedImage on <image_topic>/compressed
    camera_info_topic: camera_info  # sensor_msgs/CameraInfo; '' = use fx, fy, cx, cy below
    hand: all  # which hands get an object: all (each its own), largest, right or left
    max_hands: 2  # hands MediaPipe looks for per frame (1 for a single operator)
    tracking: false  # MediaPipe's video mode (follow hands between frames); false = detect each
    hand_length_m: 0.0  # the operator's hand, wrist to middle fingertip (metres); 0 = estimate
    fx: 0.0  # fallback intrinsics in pixels until a CameraInfo arrives; 0 = default:
    fy: 0.0  # focal length = the longer image side, principal point = the image centre
    cx: 0.0
    cy: 0.0
    checkpoint: ''  # object model weights; '' = the shipped weights (if any), none = hands only
    mesh_resolution: 64  # finest marching-cubes grid of the object mesh: 16, 32, 64 or 128
    refine: false  # test-time refinement of the hand against the object (a second object pass)
    refine_iterations: 6  # its iteration budget (Adam steps), about 7 ms each
    publish_debug_image: true  # publish ~/debug_image (the overlay; drawn only when watched)
    reliable_qos: false  # reliable input subscriptions (bag replay) instead of sensor-data QoS
    max_image_pixels: 16777216  # images with more pixels (here 4096 x 4096) are skipped
    diagnostics_period_s: 5.0  # seconds between summaries on /diagnostics and in the log
