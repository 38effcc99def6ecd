# flow_docking parameters (generated from src/params.rs by `flow_docking params`).
# Units are SI; see README "Parameters" for each one's meaning and range.
/**:
  ros__parameters:
    divergence_ref: 0.66   # [1/s] Reference divergence D_ref the controller tracks (> 0: approach)
    gain: 0.3   # [m/s] Gain k of the virtual dynamics v_t = v_{t-1} + Δt·k·(D_ref − D_t) (k = K_p/m of eq. 26; the paper's ΔK_p/m = 0.0325 per frame is k = 0.0325 m/s if its speeds are m/s)
    max_speed: 0.5   # [m/s] Upper limit of the commanded forward speed
    max_accel: 0.5   # [m/s^2] Largest increase of the commanded speed per second
    max_decel: 1.0   # [m/s^2] Largest decrease of the commanded speed per second (braking)
    allow_reverse: false   # Allow negative (reversing) commands; off: the command is clamped at zero
    min_speed: 0.005   # [m/s] Speed floor: once moving, the law braking below it ends the approach (docked, "stalled": the fallback stop when v is too small to resolve Z = τ·v, about Z ≈ 2·min_speed/D_ref)
    min_drive_speed: 0.0   # [m/s] Least non-zero forward command while approaching (0 = off): a base with a motor deadband (often 0.05-0.13 m/s) does not move below it, so the law's slow final approach would stall short of the stand-off
    standoff_distance: 0.05   # [m] Stand-off distance Z = τ·v at which the robot stops (beyond the paper)
    watchdog_timeout: 0.5   # [s] Watchdog: no image (or, with use_odometry, no odometry) for this long while moving → zero velocity, abort
    foe_lost_frames: 30   # [frames] Consecutive frames without a valid FOE (after acquisition; the speed is held meanwhile) before the approach is aborted
    max_invalid_frames: 5   # [frames] Consecutive invalid estimates (tolerated while braking) before the approach is aborted
    camera_front_offset: 0.0   # [m] Distance from the camera's optical centre forward to the robot's front (bumper); the stand-off is measured from the front, Z_front = τ·v − camera_front_offset
    standoff_window: 45   # [frames] Stand-off observer: robust inverse-variance mean over this many recent accepted wall positions τ·v + odometer
    max_divergence_error: 0.3   # A frame counts as informative when the standard error of its divergence is at most this fraction of divergence_ref; an uninformative one (noise-only flow: lens cap, textureless view) is treated as an invalid estimate: brake, abort after max_invalid_frames
    dead_reckoning_distance: 0.3   # [m] Within this distance beyond standoff_distance an uninformative image (texture too magnified close to the surface) is bridged by the observer's prediction D = 2·v/Ẑ
    blind_contrast_ratio: 0.25   # The camera counts as blind (no dead reckoning: brake, abort) when the image's grey-level contrast falls below this fraction of its running value over informative frames
    standoff_max_rel_error: 0.25   # Stand-off observer: a τ measurement whose relative standard error (se(D) from the patch fits and their scatter, over the measured D or over the D the predicted distance implies) exceeds this is not used for the distance (nor counted as a τ jump); the observer then predicts from the odometer
    stop_latency: 0.1   # [s] Time from a frame's stamp until a zero command has stopped the base (latency + braking)
    base_lag: 0.1   # [s] Time constant of the base's speed response to a command (first-order lag model used for v in Z = τ·v when there is no odometry; 0: the base follows instantly)
    acquire_timeout: 3.0   # [s] Longest time after start without a usable estimate while moving (acquisition) before abort
    stall_resume_margin: 0.02   # [m] The stall fallback (law at rest, or FOE lost at rest) docks only when the observer's stand-off estimate is within this of standoff_distance (or unknown); farther out the approach restarts from rest (reason "reacquiring")
    stall_frames: 5   # [frames] Consecutive frames with the law below min_speed before the stall fallback stops
    receding_frames: 15   # [frames] Consecutive frames with D < 0 while driving forward before the approach is aborted
    tau_jump_ratio: 3.0   # τ·v beyond this factor of the observer's prediction (either way) counts as a τ jump
    implausible_frames: 10   # [frames] Consecutive τ jumps before the approach is aborted as implausible
    autostart: false   # Start approaching as soon as the node runs (else wait for ~/start)
    lifecycle: false   # A managed (lifecycle) node: starts unconfigured and waits for `configure` and `activate` on `~/change_state` (as Nav2's lifecycle_manager sends); inactive it processes frames and publishes diagnostics but never commands motion
    estimator: "field"   # Which estimate the controller acts on: "field" (the rigid motion of a plane fitted to the whole grid flow; needs no FOE in the image), "foe" (eq. 20/21 about the FOE) or "centre" (eq. 2)
    patch:
      layout: "onboard"   # Divergence patch layout: "onboard" (two 40×40 at ±45° above the FOE, 25 px), "four_45" (four at 45°, 12 px), "single_51" (one 51×51 on the FOE) or "custom" (patch.* below)
      count: 2   # Custom layout: number of patches, spread evenly over patch.angles' range
      size: 40.0   # [px] Custom layout: patch side length (at patch.reference_width)
      distance: 25.0   # [px] Custom layout: distance of patch centres from the FOE (at patch.reference_width)
      angles: [45.0, 135.0]   # [deg] Custom layout: patch angles in degrees (0 = right, 90 = up in the image); one per patch
      above_only: false   # Drop patches whose centre lies below the anchor (a ground robot: avoid the floor)
      reference_width: 320.0   # [px] Image width the pixel sizes of patches refer to; patches scale with width/reference (0: sizes are used as given, unscaled)
      min_vectors: 12   # Minimum valid vectors per patch for its divergence to count
    foe:
      method: "lines"   # FOE combination of the per-row/column sign-count zeros: "lines" (robust line fits, intersected; exact under rotation) or "mean" (the paper's average over rows)
      min_consistency: 0.75   # Minimum mean sign consistency of the rows/columns (0.5 random, 1 a perfect single zero)
      min_lines: 3   # Minimum rows and columns showing a sign change
      border_margin: 0.0   # [px] The FOE must lie at least this far inside the image
      tracking: false   # Track the FOE over time (smoothing + jump gate); off = the paper's per-frame estimate
      smoothing: 0.5   # Tracking: smoothing factor (0 = no smoothing, 0.9 = heavy)
      gate: 40.0   # [px] Tracking: a jump larger than this is rejected for up to foe.gate_frames frames
      gate_frames: 3   # [frames] Tracking: consecutive gated frames after which a jump is accepted
    min_valid_fraction: 0.2   # Minimum fraction of valid grid vectors for an estimate
    max_frame_interval: 0.5   # [s] Largest frame interval that still forms a usable pair (a longer gap resets the pair)
    min_geometric_gain: 0.3   # Minimum geometric gain G of eq. 20 at a patch (small G: FOE too far off-axis)
    field:
      irls_passes: 2   # Whole-field estimator: reweighting passes of each plane's robust fit
      tukey_c: 4.685   # Whole-field estimator: Tukey cut-off of the residual length, in robust σ
      min_vectors: 40   # Whole-field estimator: least grid vectors a plane must explain to be used
      second_plane: true   # Whole-field estimator: fit a second plane to the vectors the first leaves out (a visible floor, a box proud of the wall); the target is the plane in the path of travel
      min_support: 0.2   # Whole-field estimator: least fraction of the vectors near the translational FOE a plane must explain to count as being in the path
      local_fraction: 0.1   # Whole-field estimator: fraction of the valid vectors, those nearest the translational FOE, over which the inverse depth of the surface ahead is measured locally
      local_threshold: 3.0   # Whole-field estimator: the local inverse depth ahead replaces the target plane's when they differ by more than this many standard errors (a box proud of a wall; 0: always the local one, which is noisier on a flat wall)
      max_vectors: 2000   # Whole-field estimator: most grid vectors fitted; beyond it every s-th vector in each direction (their LK windows overlap; at 640×480 every 3rd in each direction: 1,300 of 12,288, τ median error 0.4 → 0.5 %, at a third of the cost)
      smoothing: 0.0   # Whole-field estimator: exponential smoothing of the motion parameters between frames (0 = off: the raw per-frame fit; 0.5 halves the noise at ~1 frame of lag)
    camera:
      fx: 0.0   # [px] Fallback focal length fx when no camera_info arrives (0: from camera.hfov)
      fy: 0.0   # [px] Fallback focal length fy (0: equal to fx)
      cx: -1.0   # [px] Fallback principal point x (negative: image centre)
      cy: -1.0   # [px] Fallback principal point y (negative: image centre)
      hfov: 60.0   # [deg] Fallback horizontal field of view, used when camera.fx is 0
      rectified: false   # The images are rectified (image_rect): take fx, fy, cx, cy from camera_info's P and ignore its distortion D
    motion:
      alpha: 0.0   # Camera translation ratio α = t_x/t_z (eq. 5/7; 0 for a forward camera)
      beta: 0.0   # Camera translation ratio β = t_y/t_z (eq. 5/8; 0 for a forward camera)
      gamma: 1.0   # γ = t_z / robot speed (eq. 5; 1 for a forward camera)
    surface:
      slant_a: 0.0   # Assumed surface slant a of Z = Z0 + aX + bY (eq. 3; 0 = fronto-parallel)
      slant_b: 0.0   # Assumed surface tilt b of Z = Z0 + aX + bY (eq. 3; 0 = fronto-parallel)
    lk:
      grid_step: 5   # [px] Grid spacing of the flow field over the whole image
      max_grid_points: 12800   # Most points of that grid (on the image as lk.max_image_pixels leaves it): a larger image gets the smallest step ≥ lk.grid_step that keeps within it (12,800: 640×480 keeps step 5, 12,288 points; 800×600 gets step 7; 1280×720 at full resolution step 9, 11,440 points instead of 36,864, measured the same τ errors), so the work per frame stops growing with the resolution. 0: no bound
      max_image_pixels: 524288   # [px] Largest image the flow (and everything after it) is computed on, pixels: a larger frame is reduced by area by the smallest power of two that fits (vision::scale; never below 32 px a side). 524,288 (2^19): up to 800×600 as they come, 1280×720 and 1920×1080 halved (640×360, 960×540); 262,144 also halves 640×480 (to 320×240: 0.5× the time, τ a few tenths of a percent worse, README "Flow and pipeline speed")
      window_size: 15   # [px] LK window side (odd; an even value is rounded up)
      pyramid_levels: 3   # Pyramid levels including full resolution (max displacement ≈ window/2·2^(levels−1))
      max_iterations: 10   # Iteration limit of LK per pyramid level
      epsilon: 0.01   # [px] LK stops iterating when the update is shorter than this
      min_eigenvalue: 0.001   # [(1/px)^2] Least λ_min of the window's gradient tensor / window area, (grey level/px)² on 0..255
      patch_step: 2   # [px] Spacing of the dense flow in divergence patches at patch.reference_width, scaled with the image like the patches (rounded; 4 px at 640 wide): every patch gets the same ~21×21 vectors at any resolution. 2 measured as accurate as 1 at 320×240 (replayed looming_wall/floor_wall: same τ errors); 4 at 320×240 aborted 1 of 100 closed-loop trials
      max_residual: 20.0   # Largest mean absolute residual of a valid flow vector (grey levels on 0..255), over the window's central block |x − x_k|, |y − y_k| ≤ ⌊r/2⌋ (7 × 7 pixels of the default window)
      kernel: "auto"   # Instruction-set tier of the LK solver, the pyramid and the image decoder: "auto" (the kernel measured fastest on this CPU at start-up, about 8 ms once, logged; within 25 % the narrower (kernels may differ in the last bits in a closed loop: a stable choice keeps runs reproducible); the widest is not assumed fastest), or force "portable" (no SIMD), "avx2" or "avx512" (AVX-512 LK, AVX2 pyramid and decoder) on x86-64, "neon" on AArch64
      threads: 1   # Threads of the LK grid solver: each pyramid level's grid rows split into this many bands (at least 16 grid rows each), for latency on multi-core robot computers; the flow is the same to the bit at any count
    enable_stamped_cmd_vel: false   # Publish geometry_msgs/TwistStamped on cmd_vel instead of Twist (as Nav2; Jazzy's diff_drive_controller wants stamped)
    cmd_vel_frame_id: "base_link"   # header.frame_id of a stamped cmd_vel
    use_compressed: false   # Subscribe the image's /compressed topic (sensor_msgs/CompressedImage, JPEG or PNG) instead of the raw image
    use_odometry: false   # Subscribe odometry (nav_msgs/Odometry) for the measured forward speed
    publish_debug_image: false   # Publish ~/debug_image (rgb8: the frame with a subsampled flow arrow field coloured by validity, FOE and heading (an arrow at the border when off the image), divergence patches, τ, state and reason)
    debug_image_rate: 5.0   # [Hz] Most ~/debug_image renders per second (0: every frame); frames in between are not drawn
    diagnostics_period: 1.0   # [s] Period of the /diagnostics status
    image_qos:
      depth: 5   # History depth of the image and camera_info subscriptions (keep last N)
      reliability: "best_effort"   # Reliability of the image subscriptions; best_effort also hears reliable drivers, reliable hears only reliable ones
