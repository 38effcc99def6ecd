//! The `~/dock` action (`flow_docking_msgs/action/Dock`), served as ROS 2 actions are on the
//! wire: three services (`~/dock/_action/send_goal`, `cancel_goal`, `get_result`, each in both
//! request/reply layouts through [`super::service::Service`]) and two topics
//! (`~/dock/_action/feedback`, `~/dock/_action/status`).
//!
//! The goal bookkeeping ([`GoalTable`]) is pure and follows rcl_action: a goal is accepted
//! (ACCEPTED → EXECUTING at once), ends SUCCEEDED, ABORTED or CANCELED, and its result is kept
//! for [`RESULT_TIMEOUT`] after it ends so that a `get_result` sent late (or twice) is still
//! answered; a `get_result` for a goal still running is answered when the goal ends, one for an
//! unknown goal at once with status UNKNOWN. Every status change republishes the whole array
//! (terminal goals included until they expire). Cancel requests follow action_msgs/CancelGoal:
//! a goal id alone cancels that goal, a stamp alone every goal accepted at or before it, both
//! zero every goal; a terminal goal gives ERROR_GOAL_TERMINATED, an unknown one
//! ERROR_UNKNOWN_GOAL_ID. At most one goal executes: a new goal preempts the running one, which
//! ends CANCELED (the robot is commanded zero before the new approach begins).
//!
//! What a goal means for the robot (the node, [`super::node`]): its non-zero fields override
//! `standoff_distance`, `divergence_ref` and `max_speed` for this approach only; feedback is
//! sent on every processed frame; the supervisor's end state gives the result — docked →
//! SUCCEEDED, aborted → ABORTED with the code of [`error_code`], stopped by `~/stop`,
//! deactivation or shutdown → ABORTED with CANCELLED.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use ros2_client::{Context, Node, Publisher, QosProfile};
use rustdds::TopicKind;

use super::service::{RequestId, Service};
use crate::control::command::Reason;
use crate::msgs::{
    self, CancelGoalRequest, CancelGoalResponse, DockFeedback, DockFeedbackMessage,
    DockGetResultRequest, DockGetResultResponse, DockGoal, DockResult, DockSendGoalRequest,
    DockSendGoalResponse, GoalInfo, GoalStatus, GoalStatusArray, Uuid, cancel_code, dock_error,
    goal_status,
};
use crate::params::Params;

/// How long a finished goal's result stays available (rcl_action's default result_timeout).
pub const RESULT_TIMEOUT: Duration = Duration::from_secs(10);

/// The result error code for an approach the supervisor ended with `reason`; `acquiring`:
/// it ended before the first usable estimate (then a lost estimate is a timeout).
pub fn error_code(reason: Reason, acquiring: bool) -> u16 {
    use Reason::*;
    match reason {
        StandoffReached | Stalled => dock_error::NONE,
        FoeLost | InvalidEstimate | NonFinite if acquiring => dock_error::TIMEOUT,
        FoeLost | InvalidEstimate | NonFinite | Reacquiring => dock_error::ESTIMATION_LOST,
        StaleImage | StaleOdometry | BadImage | NoCameraInfo => dock_error::STALE_INPUT,
        ImplausibleTau | BadStamp => dock_error::IMPLAUSIBLE_TAU,
        StopRequested | Shutdown => dock_error::CANCELLED,
        _ => dock_error::UNKNOWN,
    }
}

/// The parameters of one approach: `base` with the goal's non-zero fields.
pub fn goal_params(base: &Params, g: &DockGoal) -> Result<Params, String> {
    let mut p = base.clone();
    for (name, v, field) in [
        (
            "standoff_distance",
            g.standoff_distance,
            &mut p.standoff_distance,
        ),
        ("divergence_ref", g.divergence_ref, &mut p.divergence_ref),
        ("max_speed", g.max_speed, &mut p.max_speed),
    ] {
        if !v.is_finite() || v < 0.0 {
            return Err(format!("goal {name} {v}: must be finite and >= 0"));
        }
        if v > 0.0 {
            *field = v;
        }
    }
    p.validate().map_err(|e| format!("goal: {e}"))?;
    Ok(p)
}

/// One goal the server knows.
#[derive(Clone, Debug)]
struct GoalRecord<W> {
    info: GoalInfo,
    status: i8,
    result: Option<DockResult>,
    ended: Option<Instant>,
    /// get_result requests waiting for the end.
    waiting: Vec<W>,
}

/// The goals of the action and their statuses (pure; `W` identifies a pending get_result).
#[derive(Clone, Debug)]
pub struct GoalTable<W> {
    goals: VecDeque<GoalRecord<W>>,
}

impl<W> Default for GoalTable<W> {
    fn default() -> Self {
        Self {
            goals: VecDeque::new(),
        }
    }
}

fn is_terminal(s: i8) -> bool {
    matches!(
        s,
        goal_status::SUCCEEDED | goal_status::CANCELED | goal_status::ABORTED
    )
}

impl<W> GoalTable<W> {
    /// The executing (or canceling) goal.
    pub fn active(&self) -> Option<GoalInfo> {
        self.goals
            .iter()
            .find(|g| !is_terminal(g.status))
            .map(|g| g.info)
    }

    pub fn status_of(&self, id: &Uuid) -> Option<i8> {
        self.goals
            .iter()
            .find(|g| g.info.goal_id == *id)
            .map(|g| g.status)
    }

    /// Whether `id` is already in use (a client must not reuse goal ids).
    pub fn knows(&self, id: &Uuid) -> bool {
        self.status_of(id).is_some()
    }

    /// Registers an accepted goal, executing at once.
    pub fn accept(&mut self, info: GoalInfo) {
        self.goals.push_back(GoalRecord {
            info,
            status: goal_status::EXECUTING,
            result: None,
            ended: None,
            waiting: Vec::new(),
        });
    }

    /// Marks `id` canceling (between a cancel request and the goal's end).
    pub fn canceling(&mut self, id: &Uuid) {
        if let Some(g) = self
            .goals
            .iter_mut()
            .find(|g| g.info.goal_id == *id && !is_terminal(g.status))
        {
            g.status = goal_status::CANCELING;
        }
    }

    /// Ends goal `id` with a terminal `status`; returns the get_result requests to answer.
    pub fn finish(&mut self, id: &Uuid, status: i8, result: DockResult, now: Instant) -> Vec<W> {
        match self
            .goals
            .iter_mut()
            .find(|g| g.info.goal_id == *id && !is_terminal(g.status))
        {
            Some(g) => {
                g.status = status;
                g.result = Some(result);
                g.ended = Some(now);
                std::mem::take(&mut g.waiting)
            }
            None => Vec::new(),
        }
    }

    /// A get_result request: the answer now (terminal or unknown goal), or `None` when it is
    /// kept until the goal ends.
    pub fn result_request(&mut self, id: &Uuid, w: W) -> Option<DockGetResultResponse> {
        match self.goals.iter_mut().find(|g| g.info.goal_id == *id) {
            Some(g) if is_terminal(g.status) => Some(DockGetResultResponse {
                status: g.status,
                result: g.result.clone().unwrap_or_default(),
            }),
            Some(g) => {
                g.waiting.push(w);
                None
            }
            None => Some(DockGetResultResponse {
                status: goal_status::UNKNOWN,
                result: DockResult {
                    success: false,
                    error_code: dock_error::UNKNOWN,
                    standoff_estimate: f64::NAN,
                    reason: "unknown goal".into(),
                },
            }),
        }
    }

    /// The goals a cancel request selects (action_msgs/CancelGoal rules) and the return code.
    pub fn cancel_selection(&self, req: &GoalInfo) -> (i8, Vec<GoalInfo>) {
        let zero_stamp = req.stamp == msgs::Time::default();
        let by_id = !req.goal_id.is_zero();
        let stamp_s = req.stamp.as_secs();
        if by_id && zero_stamp {
            return match self.goals.iter().find(|g| g.info.goal_id == req.goal_id) {
                None => (cancel_code::ERROR_UNKNOWN_GOAL_ID, Vec::new()),
                Some(g) if is_terminal(g.status) => {
                    (cancel_code::ERROR_GOAL_TERMINATED, Vec::new())
                }
                Some(g) => (cancel_code::ERROR_NONE, vec![g.info]),
            };
        }
        let sel: Vec<GoalInfo> = self
            .goals
            .iter()
            .filter(|g| !is_terminal(g.status))
            .filter(|g| {
                (by_id && g.info.goal_id == req.goal_id)
                    || (!by_id && zero_stamp)
                    || (!zero_stamp && g.info.stamp.as_secs() <= stamp_s)
            })
            .map(|g| g.info)
            .collect();
        // Nothing to cancel is not an error for the "all" and "by stamp" forms (rcl_action).
        (cancel_code::ERROR_NONE, sel)
    }

    /// Forgets goals that ended more than [`RESULT_TIMEOUT`] ago; whether any went.
    pub fn expire(&mut self, now: Instant) -> bool {
        let n = self.goals.len();
        self.goals.retain(|g| {
            g.ended
                .is_none_or(|t| now.saturating_duration_since(t) < RESULT_TIMEOUT)
        });
        n != self.goals.len()
    }

    pub fn status_array(&self) -> GoalStatusArray {
        GoalStatusArray {
            status_list: self
                .goals
                .iter()
                .map(|g| GoalStatus {
                    goal_info: g.info,
                    status: g.status,
                })
                .collect(),
        }
    }
}

/// The action on DDS: its three services, two topics and the goal table.
pub struct DockActionServer {
    send_goal: Service<DockSendGoalRequest, DockSendGoalResponse>,
    cancel: Service<CancelGoalRequest, CancelGoalResponse>,
    get_result: Service<DockGetResultRequest, DockGetResultResponse>,
    feedback: Publisher<DockFeedbackMessage>,
    status: Publisher<GoalStatusArray>,
    table: GoalTable<RequestId>,
    /// When the active goal was accepted (node time, s) and its fields (the overrides).
    pub accepted_at: f64,
    pub goal: Option<DockGoal>,
}

/// The DDS type name of a part of `flow_docking_msgs/action/Dock`.
fn dock_type(part: &str) -> String {
    format!("flow_docking_msgs::action::dds_::Dock_{part}_")
}

/// A topic with an explicit DDS type name (ros2-client names only `msg` types).
fn raw_topic(
    ctx: &Context,
    ros_name: &str,
    type_name: &str,
    qos: &QosProfile,
) -> anyhow::Result<rustdds::Topic> {
    ctx.domain_participant()
        .create_topic(
            format!("rt{ros_name}"),
            type_name.to_string(),
            &rustdds::QosPolicies::from(qos),
            TopicKind::NoKey,
        )
        .map_err(|e| anyhow::anyhow!("topic {ros_name}: {e:?}"))
}

/// A goal the node must decide on.
pub struct NewGoal {
    pub request: RequestId,
    pub goal_id: Uuid,
    pub goal: DockGoal,
}

impl DockActionServer {
    /// Creates the action `name` (resolved, e.g. `/robot1/flow_docking/dock`).
    pub fn new(ctx: &Context, node: &mut Node, name: &str) -> anyhow::Result<Self> {
        let srv = |s: &str| format!("{name}/_action/{s}");
        let feedback_qos = super::qos::reliable_output();
        let status_qos = super::qos::action_status();
        let feedback_topic = raw_topic(
            ctx,
            &srv("feedback"),
            &dock_type("FeedbackMessage"),
            &feedback_qos,
        )?;
        let status_topic = raw_topic(
            ctx,
            &srv("status"),
            "action_msgs::msg::dds_::GoalStatusArray_",
            &status_qos,
        )?;
        Ok(Self {
            send_goal: Service::new(
                node,
                &srv("send_goal"),
                &dock_type("SendGoal_Request"),
                &dock_type("SendGoal_Response"),
            )?,
            cancel: Service::new(
                node,
                &srv("cancel_goal"),
                "action_msgs::srv::dds_::CancelGoal_Request_",
                "action_msgs::srv::dds_::CancelGoal_Response_",
            )?,
            get_result: Service::new(
                node,
                &srv("get_result"),
                &dock_type("GetResult_Request"),
                &dock_type("GetResult_Response"),
            )?,
            feedback: node.create_publisher(&feedback_topic, Some(feedback_qos))?,
            status: node.create_publisher(&status_topic, Some(status_qos))?,
            table: GoalTable::default(),
            accepted_at: 0.0,
            goal: None,
        })
    }

    pub fn active(&self) -> Option<GoalInfo> {
        self.table.active()
    }

    fn publish_status(&self) {
        if let Err(e) = self.status.publish(self.table.status_array()) {
            log::debug!("dock action status publish: {e:?}");
        }
    }

    /// New goal requests since the last call (the node accepts or rejects each).
    pub fn take_goals(&mut self) -> Vec<NewGoal> {
        let mut out = Vec::new();
        while let Some((request, r)) = self.send_goal.try_receive() {
            out.push(NewGoal {
                request,
                goal_id: r.goal_id,
                goal: r.goal,
            });
        }
        out
    }

    /// Refuses a goal.
    pub fn reject(&mut self, g: NewGoal, stamp: msgs::Time, why: &str) {
        log::warn!("~/dock goal rejected: {why}");
        self.send_goal.respond(
            g.request,
            DockSendGoalResponse {
                accepted: false,
                stamp,
            },
        );
    }

    /// Accepts a goal (the caller has ended any running one): the response first, then the
    /// goal executing on the status topic.
    pub fn accept(&mut self, g: NewGoal, stamp: msgs::Time, now_s: f64) {
        if self.table.knows(&g.goal_id) {
            return self.reject(g, stamp, "goal id already used");
        }
        self.send_goal.respond(
            g.request,
            DockSendGoalResponse {
                accepted: true,
                stamp,
            },
        );
        self.table.accept(GoalInfo {
            goal_id: g.goal_id,
            stamp,
        });
        self.accepted_at = now_s;
        self.goal = Some(g.goal);
        self.publish_status();
    }

    /// Cancel requests since the last call: answered here; returns the active goal if it is
    /// to be cancelled (the caller stops the robot and calls [`Self::finish`] with CANCELED).
    pub fn take_cancels(&mut self) -> Option<GoalInfo> {
        let mut cancel_active = None;
        while let Some((rid, r)) = self.cancel.try_receive() {
            let (code, sel) = self.table.cancel_selection(&r.goal_info);
            for g in &sel {
                self.table.canceling(&g.goal_id);
                cancel_active = Some(*g);
            }
            if !sel.is_empty() {
                self.publish_status();
            }
            self.cancel.respond(
                rid,
                CancelGoalResponse {
                    return_code: code,
                    goals_canceling: sel,
                },
            );
        }
        cancel_active
    }

    /// Ends the active goal `id` with `status` and `result`; answers waiting get_results.
    pub fn finish(&mut self, id: &Uuid, status: i8, result: DockResult) {
        log::info!(
            "~/dock goal {}: {} (code {}, {})",
            short_id(id),
            match status {
                goal_status::SUCCEEDED => "succeeded",
                goal_status::CANCELED => "canceled",
                _ => "aborted",
            },
            result.error_code,
            result.reason
        );
        let waiting = self
            .table
            .finish(id, status, result.clone(), Instant::now());
        for w in waiting {
            self.get_result.respond(
                w,
                DockGetResultResponse {
                    status,
                    result: result.clone(),
                },
            );
        }
        self.goal = None;
        self.publish_status();
    }

    /// Feedback for the active goal.
    pub fn send_feedback(&self, fb: DockFeedback) {
        if let Some(g) = self.table.active()
            && let Err(e) = self.feedback.publish(DockFeedbackMessage {
                goal_id: g.goal_id,
                feedback: fb,
            })
        {
            log::debug!("dock feedback publish: {e:?}");
        }
    }

    /// get_result requests, expiry, and the services' pending replies; call every tick.
    pub fn poll(&mut self) {
        while let Some((rid, r)) = self.get_result.try_receive() {
            if let Some(resp) = self.table.result_request(&r.goal_id, rid.clone()) {
                self.get_result.respond(rid, resp);
            }
        }
        if self.table.expire(Instant::now()) {
            self.publish_status();
        }
        self.send_goal.poll();
        self.cancel.poll();
        self.get_result.poll();
    }
}

/// The first 4 bytes of a goal id in hex, for logs.
pub fn short_id(id: &Uuid) -> String {
    id.uuid[..4].iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(n: u8, stamp: f64) -> GoalInfo {
        GoalInfo {
            goal_id: Uuid { uuid: [n; 16] },
            stamp: msgs::Time::from_secs(stamp),
        }
    }

    fn ok_result() -> DockResult {
        DockResult {
            success: true,
            error_code: dock_error::NONE,
            standoff_estimate: 0.05,
            reason: "standoff_reached".into(),
        }
    }

    #[test]
    fn results_wait_for_the_end_and_stay_for_the_timeout() {
        let mut t: GoalTable<u32> = GoalTable::default();
        let g = info(1, 10.0);
        t.accept(g);
        assert_eq!(t.active(), Some(g));
        assert!(
            t.result_request(&g.goal_id, 7).is_none(),
            "kept until the end"
        );
        let now = Instant::now();
        let waiting = t.finish(&g.goal_id, goal_status::SUCCEEDED, ok_result(), now);
        assert_eq!(waiting, vec![7]);
        assert_eq!(t.active(), None);
        // A late get_result is answered from the table.
        let r = t.result_request(&g.goal_id, 8).expect("terminal: at once");
        assert_eq!(r.status, goal_status::SUCCEEDED);
        assert!(r.result.success);
        // Unknown goals: at once, status UNKNOWN.
        let u = t.result_request(&info(9, 0.0).goal_id, 9).unwrap();
        assert_eq!(u.status, goal_status::UNKNOWN);
        assert!(!u.result.success);
        // Expiry after RESULT_TIMEOUT.
        assert!(!t.expire(now + Duration::from_secs(5)));
        assert!(t.expire(now + RESULT_TIMEOUT + Duration::from_millis(1)));
        assert_eq!(t.status_array().status_list.len(), 0);
        // A second finish of the same goal does nothing.
        assert!(
            t.finish(&g.goal_id, goal_status::ABORTED, ok_result(), now)
                .is_empty()
        );
    }

    #[test]
    fn cancel_rules_follow_action_msgs() {
        let mut t: GoalTable<u32> = GoalTable::default();
        let (a, b) = (info(1, 10.0), info(2, 20.0));
        t.accept(a);
        t.finish(
            &a.goal_id,
            goal_status::ABORTED,
            DockResult::default(),
            Instant::now(),
        );
        t.accept(b);
        // By id.
        assert_eq!(
            t.cancel_selection(&GoalInfo {
                goal_id: b.goal_id,
                stamp: msgs::Time::default()
            }),
            (cancel_code::ERROR_NONE, vec![b])
        );
        assert_eq!(
            t.cancel_selection(&GoalInfo {
                goal_id: a.goal_id,
                stamp: msgs::Time::default()
            })
            .0,
            cancel_code::ERROR_GOAL_TERMINATED
        );
        assert_eq!(
            t.cancel_selection(&info(5, 0.0)).0,
            cancel_code::ERROR_UNKNOWN_GOAL_ID
        );
        // All (both zero), and by stamp.
        assert_eq!(
            t.cancel_selection(&GoalInfo::default()),
            (cancel_code::ERROR_NONE, vec![b])
        );
        let before = GoalInfo {
            goal_id: Uuid::default(),
            stamp: msgs::Time::from_secs(15.0),
        };
        assert_eq!(
            t.cancel_selection(&before),
            (cancel_code::ERROR_NONE, vec![])
        );
        let after = GoalInfo {
            goal_id: Uuid::default(),
            stamp: msgs::Time::from_secs(25.0),
        };
        assert_eq!(
            t.cancel_selection(&after),
            (cancel_code::ERROR_NONE, vec![b])
        );
        t.canceling(&b.goal_id);
        assert_eq!(t.status_of(&b.goal_id), Some(goal_status::CANCELING));
        assert_eq!(t.active(), Some(b), "canceling is still active");
    }

    #[test]
    fn error_codes_by_failure_class() {
        assert_eq!(error_code(Reason::StandoffReached, false), dock_error::NONE);
        assert_eq!(
            error_code(Reason::FoeLost, false),
            dock_error::ESTIMATION_LOST
        );
        assert_eq!(error_code(Reason::FoeLost, true), dock_error::TIMEOUT);
        assert_eq!(
            error_code(Reason::StaleImage, false),
            dock_error::STALE_INPUT
        );
        assert_eq!(
            error_code(Reason::StaleOdometry, true),
            dock_error::STALE_INPUT
        );
        assert_eq!(
            error_code(Reason::ImplausibleTau, false),
            dock_error::IMPLAUSIBLE_TAU
        );
        assert_eq!(
            error_code(Reason::StopRequested, false),
            dock_error::CANCELLED
        );
        assert_eq!(
            error_code(Reason::BadParameters, false),
            dock_error::UNKNOWN
        );
    }

    #[test]
    fn goal_fields_override_only_when_non_zero_and_are_validated() {
        let base = Params::default();
        let p = goal_params(&base, &DockGoal::default()).unwrap();
        assert_eq!(p.standoff_distance, base.standoff_distance);
        assert_eq!(p.max_speed, base.max_speed);
        let p = goal_params(
            &base,
            &DockGoal {
                standoff_distance: 0.2,
                divergence_ref: 0.0,
                max_speed: 0.1,
            },
        )
        .unwrap();
        assert_eq!(p.standoff_distance, 0.2);
        assert_eq!(p.divergence_ref, base.divergence_ref);
        assert_eq!(p.max_speed, 0.1);
        for bad in [f64::NAN, -1.0, f64::INFINITY] {
            let g = DockGoal {
                standoff_distance: bad,
                ..DockGoal::default()
            };
            assert!(goal_params(&base, &g).is_err(), "{bad}");
        }
        // Out of the parameter's range: refused by the table's validation.
        let g = DockGoal {
            max_speed: 1e6,
            ..DockGoal::default()
        };
        assert!(goal_params(&base, &g).is_err());
    }
}
