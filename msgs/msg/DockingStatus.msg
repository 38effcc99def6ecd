# flow_docking_msgs/msg/DockingStatus — the node's ~/status, one per processed frame.
# Field by field the same as src/msgs.rs::DockingStatus (CDR is positional: keep the order).
# Units: divergences in 1/s (> 0 for an expanding image, i.e. approaching), times in s,
# speeds in m/s, distances in m, FOE in pixels of the input image. NaN where not available.

std_msgs/Header header        # stamp of the frame this status is about
string state                  # idle, approaching, docked, aborted
string reason                 # reason code of the command (see README "Reasons")
float64 divergence            # divergence the controller acts on (1/s)
float64 divergence_ref        # D_ref (1/s)
float64 tau                   # time to contact the controller acts on (s), whichever estimate supplied it
float64 tau_foe               # tau from the patches about the FOE (eq. 20/21)
float64 tau_centre            # tau = 2/D from the patches about the image centre (eq. 2)
float64 divergence_foe        # 2/tau_foe (1/s)
float64 divergence_centre     # mean divergence of the centre patches (1/s)
float64 foe_x                 # focus of expansion, x (px, right)
float64 foe_y                 # focus of expansion, y (px, down)
bool foe_valid
float64[] patch_divergence    # per patch of the selected estimator (1/s; NaN if rejected)
uint32 valid_vectors          # flow vectors that tracked
uint32 total_vectors
float64 commanded_speed       # forward speed published on cmd_vel (m/s)
float64 measured_speed        # from odometry when use_odometry (m/s)
float64 standoff_estimate     # distance to the surface Z = tau * v (m)
float64 processing_ms         # time spent in the pipeline for this frame (ms)
string tau_source             # which estimate supplied tau: field, foe, centre, prediction (dead reckoning), or empty
float64 tau_field             # tau along the direction of travel from the whole-field rigid-motion fit (s)
float64 divergence_field      # 2/tau_field (1/s)
float64 heading_x             # translational FOE (image of the direction of travel), x (px; may lie outside the image)
float64 heading_y             # translational FOE, y (px)
float64 gain                  # gain k of the law in force (m/s)
