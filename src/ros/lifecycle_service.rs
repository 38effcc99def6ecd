//! The lifecycle services and `~/transition_event` of a managed node (`lifecycle:=true`): the
//! DDS side of [`super::lifecycle`]. Queries are answered here; `change_state` requests are
//! handed to the node ([`LifecycleServer::take_changes`]), which runs its callbacks through
//! [`LifecycleServer::run`] and gets the reply and the events sent.

use ros2_client::{Node, Publisher};

use super::lifecycle::{Callback, CallbackResult, Lifecycle, Step};
use super::service::{RequestId, Service};
use crate::msgs::{
    ChangeStateRequest, ChangeStateResponse, EmptyRequest, GetAvailableStatesResponse,
    GetAvailableTransitionsResponse, GetStateResponse, TransitionEvent,
};

pub struct LifecycleServer {
    machine: Lifecycle,
    get_state: Service<EmptyRequest, GetStateResponse>,
    change_state: Service<ChangeStateRequest, ChangeStateResponse>,
    available_states: Service<EmptyRequest, GetAvailableStatesResponse>,
    available_transitions: Service<EmptyRequest, GetAvailableTransitionsResponse>,
    transition_graph: Service<EmptyRequest, GetAvailableTransitionsResponse>,
    events: Publisher<TransitionEvent>,
}

/// A `change_state` request, resolved against the current state.
pub struct Change {
    request: RequestId,
    pub step: Result<Step, String>,
}

impl LifecycleServer {
    /// The services under the node's fully qualified name `fqn`, starting unconfigured.
    pub fn new(node: &mut Node, fqn: &str) -> anyhow::Result<Self> {
        let name = |s: &str| format!("{fqn}/{s}");
        let pkg = "lifecycle_msgs";
        let q = super::qos::reliable_output();
        let topic = super::node::topic::<TransitionEvent>(node, &name("transition_event"), &q)?;
        Ok(Self {
            machine: Lifecycle::new(),
            get_state: Service::new_srv(node, &name("get_state"), pkg, "GetState")?,
            change_state: Service::new_srv(node, &name("change_state"), pkg, "ChangeState")?,
            available_states: Service::new_srv(
                node,
                &name("get_available_states"),
                pkg,
                "GetAvailableStates",
            )?,
            available_transitions: Service::new_srv(
                node,
                &name("get_available_transitions"),
                pkg,
                "GetAvailableTransitions",
            )?,
            transition_graph: Service::new_srv(
                node,
                &name("get_transition_graph"),
                pkg,
                "GetAvailableTransitions",
            )?,
            events: node.create_publisher(&topic, Some(q))?,
        })
    }

    pub fn machine(&self) -> &Lifecycle {
        &self.machine
    }

    /// Answers the queries; returns the `change_state` requests for the node to run.
    pub fn take_changes(&mut self) -> Vec<Change> {
        while let Some((id, _)) = self.get_state.try_receive() {
            self.get_state.respond(
                id,
                GetStateResponse {
                    current_state: self.machine.current(),
                },
            );
        }
        while let Some((id, _)) = self.available_states.try_receive() {
            self.available_states.respond(
                id,
                GetAvailableStatesResponse {
                    available_states: Lifecycle::available_states(),
                },
            );
        }
        while let Some((id, _)) = self.available_transitions.try_receive() {
            self.available_transitions.respond(
                id,
                GetAvailableTransitionsResponse {
                    available_transitions: self.machine.available_transitions(),
                },
            );
        }
        while let Some((id, _)) = self.transition_graph.try_receive() {
            self.transition_graph.respond(
                id,
                GetAvailableTransitionsResponse {
                    available_transitions: Lifecycle::transition_graph(),
                },
            );
        }
        let mut out = Vec::new();
        while let Some((request, r)) = self.change_state.try_receive() {
            out.push(Change {
                request,
                step: self.machine.resolve(&r.transition),
            });
        }
        out
    }

    /// Runs one change: `callback` does the node's part. Publishes the events, answers the
    /// request; returns whether the transition succeeded.
    pub fn run(
        &mut self,
        change: Change,
        stamp_ns: u64,
        callback: impl FnOnce(Callback) -> CallbackResult,
    ) -> bool {
        let ok = match change.step {
            Err(e) => {
                log::warn!("~/change_state refused: {e}");
                false
            }
            Ok(step) => {
                let from = self.machine.current().label;
                // The node's callbacks never fail with an error of their own beyond what
                // `callback` reports; errorprocessing then cleans up to unconfigured.
                let (ok, events) = self
                    .machine
                    .run(step, stamp_ns, callback, || CallbackResult::Success);
                log::info!(
                    "lifecycle: {} from {from} → {}{}",
                    step.label,
                    self.machine.current().label,
                    if ok { "" } else { " (callback failed)" }
                );
                for e in events {
                    if let Err(err) = self.events.publish(e) {
                        log::debug!("transition_event publish: {err:?}");
                    }
                }
                ok
            }
        };
        self.change_state
            .respond(change.request, ChangeStateResponse { success: ok });
        ok
    }

    /// Replies waiting for their reader; call every tick.
    pub fn poll(&mut self) {
        self.get_state.poll();
        self.change_state.poll();
        self.available_states.poll();
        self.available_transitions.poll();
        self.transition_graph.poll();
    }
}
