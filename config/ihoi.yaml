# Parameters of ihoi_node with their defaults. Generated from ihoi_ros/interface.py:
#   python -m ihoi_ros.interface --yaml > config/ihoi.yaml
# Use: ihoi_node --ros-args --params-file config/ihoi.yaml
ihoi_node:
  ros__parameters:
    # Input Image topic; rgb8, bgr8, rgba8, bgra8 or mono8
    image_topic: 'image'
    # raw or compressed (CompressedImage on <image_topic>/compressed); image_transport's names,
    # jpeg or png (one of raw, compressed)
    image_transport: 'raw'
    # Input CameraInfo topic ('' = <image namespace>/camera_info); 'none' = use fx, fy, cx, cy. An
    # unusable one (K zero, NaN) is ignored with a warning
    camera_info_topic: ''
    # Aligned depth Image topic (16UC1 mm or 32FC1 m, 0/NaN = no reading), e.g.
    # aligned_depth_to_color/image_raw, best with checkpoint rgbd; '' = RGB only
    depth_topic: ''
    # Metres per depth unit; 0 = by encoding (0.001 for 16UC1, 1 for 32FC1) (0 to 10)
    depth_scale: 0.0
    # Largest stamp difference between a frame and its depth image, seconds; a frame without one
    # runs RGB-only (0 to 1)
    depth_tolerance_s: 0.02
    # Longest a frame waits for a depth image at or after its stamp, seconds (aligned depth often
    # arrives after its colour frame); frames stop waiting after a wait in vain once no depth has
    # come for 2 s (0 to 1)
    depth_wait_s: 0.1
    # Input reliability: auto, reliable or best_effort; auto = as the image publishers (reliable if
    # all are) (one of auto, reliable, best_effort)
    qos: 'auto'
    # Trade a frame that waited over half the camera's frame interval for the next one when it is
    # due; fresher output, a few frames fewer processed
    fresh_frames: true
    # Which hands get an object: all, largest, right or left; all: every hand its own, the others:
    # the largest (of that side) (one of all, largest, right, left; dynamic)
    hand: 'all'
    # Hands MediaPipe looks for per frame (1 to 4)
    max_hands: 2
    # MediaPipe's video mode; follows hands between frames (frames in order)
    tracking: false
    # The operator's hand length, wrist to middle fingertip, metres; 0 = estimate (0 to 0.4)
    hand_length_m: 0.0
    # Intrinsics, pixels, until a usable CameraInfo; fx: 0 = not given (one focal length serves
    # both axes; none: the longer image side) (0 to 100000; dynamic)
    fx: 0.0
    # Focal length y, pixels (as fx) (0 to 100000; dynamic)
    fy: 0.0
    # Principal point x, pixels (as fx); 0 = the image centre (0 to 100000; dynamic)
    cx: 0.0
    # Principal point y, pixels (as fx); 0 = the image centre (0 to 100000; dynamic)
    cy: 0.0
    # Object model weights ('' = the shipped ones); 'rgbd' = the shipped RGB-D model, for a
    # depth_topic; 'none' = hands only
    checkpoint: ''
    # Finest marching-cubes grid of the object mesh, cells per side (one of 16, 32, 64, 128)
    mesh_resolution: 64
    # Refine the hand against the object, refine_iterations Adam steps; a second object pass
    refine: false
    # Adam steps of the refinement (1 to 200)
    refine_iterations: 6
    # Track ids as Marker ids and on ~/hand_tracks; smoothing and fusion need it
    tracks: true
    # One Euro smoothing of each track's joints, wrist and scale; smoothing_min_cutoff_hz and
    # smoothing_beta trade jitter for lag
    smoothing: true
    # One Euro cutoff at rest, Hz: lower = smoother, more lag (0.01 to 100)
    smoothing_min_cutoff_hz: 4.0
    # One Euro cutoff rise with speed: higher = less lag in motion (0 to 100)
    smoothing_beta: 0.2
    # Fuse each track's object over a steady grasp; SDF average in the wrist frame
    fuse_object: true
    # Publish each frame after its hands, with its track's latest object; the object stage runs
    # beside, a new track's first frame waits for its own. Needs tracks
    object_async: false
    # Publish ~/debug_image; drawn only while something subscribes (dynamic)
    publish_debug_image: true
    # Budget of a second MediaPipe pass on tiles, milliseconds; runs when no hand or only a small
    # one was found; 0 = off (off with tracking) (0 to 1000)
    hand_search_budget_ms: 0.0
    # Torch threads of the object stage; 0 = torch default (0 to 64)
    torch_threads: 1
    # Larger images are skipped with a warning (1 to 268435456)
    max_image_pixels: 16777216
    # Seconds between diagnostics summaries; on /diagnostics and in the log (0.5 to 600)
    diagnostics_period_s: 5.0
