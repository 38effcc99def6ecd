//! The managed-node state machine of ROS 2 (`lifecycle_msgs`, rcl_lifecycle's default machine),
//! pure: no DDS here. [`super::node`] serves it on `~/get_state`, `~/change_state`,
//! `~/get_available_states`, `~/get_available_transitions`, `~/get_transition_graph` and
//! announces every step on `~/transition_event` when the `lifecycle` parameter is true.
//!
//! Primary states: unconfigured (1) → inactive (2) → active (3), and finalized (4). A
//! transition such as `configure` (1) moves the node into a *transition state*
//! (`configuring`, 10), runs the node's callback, and completes by the callback's result:
//!
//! | transition | from | via | success → | failure → |
//! |---|---|---|---|---|
//! | configure (1) | unconfigured | configuring (10) | inactive | unconfigured |
//! | cleanup (2) | inactive | cleaningup (11) | unconfigured | inactive |
//! | activate (3) | inactive | activating (13) | active | inactive |
//! | deactivate (4) | active | deactivating (14) | inactive | active |
//! | shutdown (5/6/7) | unconfigured/inactive/active | shuttingdown (12) | finalized | finalized |
//!
//! A callback *error* goes to `errorprocessing` (15), whose own callback decides between
//! unconfigured (success) and finalized. Each move is one `TransitionEvent` (so a successful
//! change is two events, an error three). rclcpp leaves the event's `timestamp` 0 and its
//! `transition` empty; we fill both (the node clock in ns and the transition taken), which
//! consumers that read only the states do not mind. A `change_state` request names the
//! transition by label (which wins when not empty) or by id; one not available from the
//! current state is refused (`success = false`, the state unchanged), as rcl_lifecycle does.

use crate::msgs::{LifecycleState, LifecycleTransition, TransitionDescription, TransitionEvent};

/// lifecycle_msgs/msg/State ids.
pub mod state {
    pub const UNKNOWN: u8 = 0;
    pub const UNCONFIGURED: u8 = 1;
    pub const INACTIVE: u8 = 2;
    pub const ACTIVE: u8 = 3;
    pub const FINALIZED: u8 = 4;
    pub const CONFIGURING: u8 = 10;
    pub const CLEANINGUP: u8 = 11;
    pub const SHUTTINGDOWN: u8 = 12;
    pub const ACTIVATING: u8 = 13;
    pub const DEACTIVATING: u8 = 14;
    pub const ERRORPROCESSING: u8 = 15;
}

/// lifecycle_msgs/msg/Transition ids (the ones a client requests).
pub mod transition {
    pub const CONFIGURE: u8 = 1;
    pub const CLEANUP: u8 = 2;
    pub const ACTIVATE: u8 = 3;
    pub const DEACTIVATE: u8 = 4;
    pub const UNCONFIGURED_SHUTDOWN: u8 = 5;
    pub const INACTIVE_SHUTDOWN: u8 = 6;
    pub const ACTIVE_SHUTDOWN: u8 = 7;
}

/// Every state in rcl_lifecycle's registration order.
const STATES: [(u8, &str); 11] = [
    (state::UNKNOWN, "unknown"),
    (state::UNCONFIGURED, "unconfigured"),
    (state::INACTIVE, "inactive"),
    (state::ACTIVE, "active"),
    (state::FINALIZED, "finalized"),
    (state::CONFIGURING, "configuring"),
    (state::CLEANINGUP, "cleaningup"),
    (state::SHUTTINGDOWN, "shuttingdown"),
    (state::ACTIVATING, "activating"),
    (state::DEACTIVATING, "deactivating"),
    (state::ERRORPROCESSING, "errorprocessing"),
];

/// Every transition (id, label, start, goal) in rcl_lifecycle's registration order.
const TRANSITIONS: [(u8, &str, u8, u8); 25] = {
    use state::*;
    [
        (1, "configure", UNCONFIGURED, CONFIGURING),
        (10, "transition_success", CONFIGURING, INACTIVE),
        (11, "transition_failure", CONFIGURING, UNCONFIGURED),
        (12, "transition_error", CONFIGURING, ERRORPROCESSING),
        (2, "cleanup", INACTIVE, CLEANINGUP),
        (20, "transition_success", CLEANINGUP, UNCONFIGURED),
        (21, "transition_failure", CLEANINGUP, INACTIVE),
        (22, "transition_error", CLEANINGUP, ERRORPROCESSING),
        (3, "activate", INACTIVE, ACTIVATING),
        (30, "transition_success", ACTIVATING, ACTIVE),
        (31, "transition_failure", ACTIVATING, INACTIVE),
        (32, "transition_error", ACTIVATING, ERRORPROCESSING),
        (4, "deactivate", ACTIVE, DEACTIVATING),
        (40, "transition_success", DEACTIVATING, INACTIVE),
        (41, "transition_failure", DEACTIVATING, ACTIVE),
        (42, "transition_error", DEACTIVATING, ERRORPROCESSING),
        (5, "shutdown", UNCONFIGURED, SHUTTINGDOWN),
        (6, "shutdown", INACTIVE, SHUTTINGDOWN),
        (7, "shutdown", ACTIVE, SHUTTINGDOWN),
        (50, "transition_success", SHUTTINGDOWN, FINALIZED),
        (51, "transition_failure", SHUTTINGDOWN, FINALIZED),
        (52, "transition_error", SHUTTINGDOWN, ERRORPROCESSING),
        (60, "transition_success", ERRORPROCESSING, UNCONFIGURED),
        (61, "transition_failure", ERRORPROCESSING, FINALIZED),
        (62, "transition_error", ERRORPROCESSING, FINALIZED),
    ]
};

/// The `lifecycle_msgs/msg/State` of id `id`.
pub fn state_msg(id: u8) -> LifecycleState {
    let label = STATES.iter().find(|s| s.0 == id).map_or("unknown", |s| s.1);
    LifecycleState {
        id,
        label: label.to_string(),
    }
}

fn description(t: &(u8, &str, u8, u8)) -> TransitionDescription {
    TransitionDescription {
        transition: LifecycleTransition {
            id: t.0,
            label: t.1.to_string(),
        },
        start_state: state_msg(t.2),
        goal_state: state_msg(t.3),
    }
}

/// What the node's callback is asked to do for a requested transition.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Callback {
    Configure,
    Cleanup,
    Activate,
    Deactivate,
    Shutdown,
}

/// A callback's outcome (rclcpp_lifecycle's `CallbackReturn`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CallbackResult {
    Success,
    Failure,
    Error,
}

/// A `change_state` request resolved against the current state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Step {
    pub id: u8,
    pub label: &'static str,
    pub callback: Callback,
}

/// The state machine: the current state and how to leave it.
#[derive(Clone, Debug)]
pub struct Lifecycle {
    current: u8,
}

impl Default for Lifecycle {
    fn default() -> Self {
        Self::new()
    }
}

impl Lifecycle {
    /// A managed node starts unconfigured.
    pub fn new() -> Self {
        Self {
            current: state::UNCONFIGURED,
        }
    }

    /// The current state's id (a primary state between requests).
    pub fn current_id(&self) -> u8 {
        self.current
    }

    pub fn current(&self) -> LifecycleState {
        state_msg(self.current)
    }

    pub fn is_active(&self) -> bool {
        self.current == state::ACTIVE
    }

    /// All states, for `~/get_available_states`.
    pub fn available_states() -> Vec<LifecycleState> {
        STATES.iter().map(|s| state_msg(s.0)).collect()
    }

    /// The transitions a client may request now, for `~/get_available_transitions`.
    pub fn available_transitions(&self) -> Vec<TransitionDescription> {
        TRANSITIONS
            .iter()
            .filter(|t| t.2 == self.current && t.0 < 10)
            .map(description)
            .collect()
    }

    /// Every registered transition, for `~/get_transition_graph`.
    pub fn transition_graph() -> Vec<TransitionDescription> {
        TRANSITIONS.iter().map(description).collect()
    }

    /// Resolves a `change_state` request: the label when not empty, else the id, among the
    /// current state's transitions.
    pub fn resolve(&self, req: &LifecycleTransition) -> Result<Step, String> {
        let mut from_here = TRANSITIONS
            .iter()
            .filter(|t| t.2 == self.current && t.0 < 10);
        let found = if req.label.is_empty() {
            from_here.find(|t| t.0 == req.id)
        } else {
            from_here.find(|t| t.1 == req.label)
        };
        let Some(t) = found else {
            let what = if req.label.is_empty() {
                format!("transition id {}", req.id)
            } else {
                format!("transition '{}'", req.label)
            };
            let avail: Vec<String> = self
                .available_transitions()
                .iter()
                .map(|d| format!("{} ({})", d.transition.label, d.transition.id))
                .collect();
            return Err(format!(
                "{what} is not available in state {}; available: {}",
                state_msg(self.current).label,
                if avail.is_empty() {
                    "none".to_string()
                } else {
                    avail.join(", ")
                }
            ));
        };
        let callback = match t.0 {
            transition::CONFIGURE => Callback::Configure,
            transition::CLEANUP => Callback::Cleanup,
            transition::ACTIVATE => Callback::Activate,
            transition::DEACTIVATE => Callback::Deactivate,
            _ => Callback::Shutdown,
        };
        Ok(Step {
            id: t.0,
            label: t.1,
            callback,
        })
    }

    /// Moves along `(id, label)` from the current state, returning the event.
    fn trigger(&mut self, id: u8, label: &str, stamp_ns: u64) -> TransitionEvent {
        let t = TRANSITIONS
            .iter()
            .find(|t| t.2 == self.current && (t.0 == id || (id == 0 && t.1 == label)))
            .copied()
            // Every (state, outcome) pair of the default machine is registered; this only
            // guards against a table edit that breaks that.
            .unwrap_or((id, "transition_error", self.current, state::FINALIZED));
        let ev = TransitionEvent {
            timestamp: stamp_ns,
            transition: LifecycleTransition {
                id: t.0,
                label: t.1.to_string(),
            },
            start_state: state_msg(t.2),
            goal_state: state_msg(t.3),
        };
        self.current = t.3;
        ev
    }

    /// Runs a resolved step: into the transition state, the node's `callback`, then out by
    /// its result (through `errorprocessing` and `on_error` on an error). Returns whether the
    /// callback succeeded and the events in order.
    pub fn run(
        &mut self,
        step: Step,
        stamp_ns: u64,
        callback: impl FnOnce(Callback) -> CallbackResult,
        on_error: impl FnOnce() -> CallbackResult,
    ) -> (bool, Vec<TransitionEvent>) {
        let mut events = vec![self.trigger(step.id, step.label, stamp_ns)];
        let r = callback(step.callback);
        let outcome = |r: CallbackResult| match r {
            CallbackResult::Success => "transition_success",
            CallbackResult::Failure => "transition_failure",
            CallbackResult::Error => "transition_error",
        };
        events.push(self.trigger(0, outcome(r), stamp_ns));
        if self.current == state::ERRORPROCESSING {
            let e = on_error();
            events.push(self.trigger(0, outcome(e), stamp_ns));
        }
        (r == CallbackResult::Success, events)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(id: u8, label: &str) -> LifecycleTransition {
        LifecycleTransition {
            id,
            label: label.into(),
        }
    }

    fn walk(lc: &mut Lifecycle, id: u8, r: CallbackResult) -> (bool, Vec<(u8, u8)>) {
        let step = lc.resolve(&req(id, "")).expect("available");
        let (ok, ev) = lc.run(step, 7, |_| r, || CallbackResult::Success);
        (
            ok,
            ev.iter()
                .map(|e| (e.start_state.id, e.goal_state.id))
                .collect(),
        )
    }

    #[test]
    fn the_standard_walk_and_its_events() {
        let mut lc = Lifecycle::new();
        assert_eq!(lc.current().label, "unconfigured");
        let ok = CallbackResult::Success;
        assert_eq!(
            walk(&mut lc, transition::CONFIGURE, ok),
            (true, vec![(1, 10), (10, 2)])
        );
        assert_eq!(
            walk(&mut lc, transition::ACTIVATE, ok),
            (true, vec![(2, 13), (13, 3)])
        );
        assert!(lc.is_active());
        assert_eq!(
            walk(&mut lc, transition::DEACTIVATE, ok),
            (true, vec![(3, 14), (14, 2)])
        );
        assert_eq!(
            walk(&mut lc, transition::CLEANUP, ok),
            (true, vec![(2, 11), (11, 1)])
        );
        assert_eq!(
            walk(&mut lc, transition::UNCONFIGURED_SHUTDOWN, ok),
            (true, vec![(1, 12), (12, 4)])
        );
        assert_eq!(lc.current().label, "finalized");
        assert!(lc.available_transitions().is_empty());
    }

    #[test]
    fn failure_returns_and_error_goes_through_errorprocessing() {
        let mut lc = Lifecycle::new();
        assert_eq!(
            walk(&mut lc, transition::CONFIGURE, CallbackResult::Failure),
            (false, vec![(1, 10), (10, 1)])
        );
        assert_eq!(
            walk(&mut lc, transition::CONFIGURE, CallbackResult::Error),
            (false, vec![(1, 10), (10, 15), (15, 1)])
        );
        assert_eq!(lc.current_id(), state::UNCONFIGURED);
    }

    #[test]
    fn requests_by_label_win_and_unavailable_ones_are_refused() {
        let mut lc = Lifecycle::new();
        // The label wins over a wrong id.
        let s = lc.resolve(&req(3, "configure")).unwrap();
        assert_eq!(s.id, transition::CONFIGURE);
        let e = lc.resolve(&req(transition::ACTIVATE, "")).unwrap_err();
        assert!(e.contains("not available in state unconfigured"), "{e}");
        assert!(
            e.contains("configure (1)") && e.contains("shutdown (5)"),
            "{e}"
        );
        assert!(lc.resolve(&req(0, "fly")).is_err());
        // Refused requests leave the state alone.
        assert_eq!(lc.current_id(), state::UNCONFIGURED);
        let step = lc.resolve(&req(transition::CONFIGURE, "")).unwrap();
        lc.run(
            step,
            0,
            |_| CallbackResult::Success,
            || CallbackResult::Success,
        );
        let labels: Vec<_> = lc
            .available_transitions()
            .iter()
            .map(|d| (d.transition.id, d.transition.label.clone()))
            .collect();
        assert_eq!(
            labels,
            vec![
                (2, "cleanup".into()),
                (3, "activate".into()),
                (6, "shutdown".into())
            ]
        );
        // "shutdown" by label from inactive is transition 6.
        assert_eq!(lc.resolve(&req(0, "shutdown")).unwrap().id, 6);
    }

    #[test]
    fn states_and_graph_are_complete() {
        let s = Lifecycle::available_states();
        assert_eq!(s.len(), 11);
        assert_eq!(s[4].label, "finalized");
        assert_eq!(s[10].id, state::ERRORPROCESSING);
        let g = Lifecycle::transition_graph();
        assert_eq!(g.len(), 25);
        // Every transition state has its three outcomes.
        for ts in [10u8, 11, 12, 13, 14, 15] {
            assert_eq!(
                g.iter().filter(|d| d.start_state.id == ts).count(),
                3,
                "{ts}"
            );
        }
    }
}
