//! The six `rcl_interfaces` parameter services (`ros2 param get/set/list/describe/dump`) of the
//! node, answered from [`Params`] and its spec table — one list of parameters, no second one.
//!
//! ros2-client has its own parameter server (in its `Spinner`), but it describes parameters
//! without types, ranges or read-only flags, refuses an integer for a double (`ros2 param set
//! /flow_docking gain 1`) and subscribes `/clock` with the wrong type; the node therefore runs
//! no `Spinner` and serves these itself, each a [`Service`] answering Fast DDS and Cyclone DDS
//! clients in their own layout.
//!
//! Run-time changes are validated with [`Params::set_at_runtime`]; a refused value keeps the old
//! one and the reply carries the reason. Accepted values go to the pipeline through the caller's
//! `apply` (→ `Pipeline::set_params`, effective from the next frame).
//!
//! `/parameter_events` (`rcl_interfaces/msg/ParameterEvent`, QoS as rclcpp: reliable, volatile,
//! keep last 1,000) hears of every parameter as rclcpp tells it: one event per declaration at
//! start-up (`new_parameters`), one per parameter accepted by `set_parameters` and one per
//! accepted `set_parameters_atomically` call (`changed_parameters`); `node` is the fully
//! qualified name.

use ros2_client::Node;
use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces::{
    DescribeParametersRequest, DescribeParametersResponse, GetParameterTypesRequest,
    GetParameterTypesResponse, GetParametersRequest, GetParametersResponse, ListParametersRequest,
    ListParametersResponse, ListParametersResult, SetParametersAtomicallyResponse,
    SetParametersRequest, SetParametersResponse,
};

use super::service::Service;

use crate::params::{ParamError, ParamKind, ParamSpec, ParamValue, Params};

/// rcl_interfaces/msg/ParameterEvent (fields in .msg order).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct ParameterEvent {
    pub stamp: crate::msgs::Time,
    pub node: String,
    pub new_parameters: Vec<raw::Parameter>,
    pub changed_parameters: Vec<raw::Parameter>,
    pub deleted_parameters: Vec<raw::Parameter>,
}

/// Name of the built-in parameter every ROS node has.
pub const USE_SIM_TIME: &str = "use_sim_time";

/// The parameter values the services answer from: [`Params`] plus `use_sim_time`.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamState {
    pub params: Params,
    pub use_sim_time: bool,
}

/// ROS 2 ParameterType codes.
fn kind_code(k: ParamKind) -> u8 {
    match k {
        ParamKind::Bool => raw::ParameterType::BOOL,
        ParamKind::Int => raw::ParameterType::INTEGER,
        ParamKind::Double => raw::ParameterType::DOUBLE,
        ParamKind::Str => raw::ParameterType::STRING,
        ParamKind::DoubleArray => raw::ParameterType::DOUBLE_ARRAY,
    }
}

fn empty_value() -> raw::ParameterValue {
    raw::ParameterValue {
        ptype: raw::ParameterType::NOT_SET,
        boolean_value: false,
        int_value: 0,
        double_value: 0.0,
        string_value: String::new(),
        byte_array: Vec::new(),
        bool_array: Vec::new(),
        int_array: Vec::new(),
        double_array: Vec::new(),
        string_array: Vec::new(),
    }
}

/// Our value as a ROS ParameterValue.
pub fn to_ros(v: &ParamValue) -> raw::ParameterValue {
    let mut r = empty_value();
    match v {
        ParamValue::Bool(b) => {
            r.ptype = raw::ParameterType::BOOL;
            r.boolean_value = *b;
        }
        ParamValue::Int(i) => {
            r.ptype = raw::ParameterType::INTEGER;
            r.int_value = *i;
        }
        ParamValue::Double(d) => {
            r.ptype = raw::ParameterType::DOUBLE;
            r.double_value = *d;
        }
        ParamValue::Str(s) => {
            r.ptype = raw::ParameterType::STRING;
            r.string_value = s.clone();
        }
        ParamValue::DoubleArray(a) => {
            r.ptype = raw::ParameterType::DOUBLE_ARRAY;
            r.double_array = a.clone();
        }
    }
    r
}

/// A ROS ParameterValue as ours. Integer arrays are accepted for double arrays (`ros2 param set
/// /flow_docking patch.angles "[45, 135]"`); the declared type is checked by [`Params::set`].
pub fn from_ros(v: &raw::ParameterValue) -> Result<ParamValue, String> {
    Ok(match v.ptype {
        raw::ParameterType::BOOL => ParamValue::Bool(v.boolean_value),
        raw::ParameterType::INTEGER => ParamValue::Int(v.int_value),
        raw::ParameterType::DOUBLE => ParamValue::Double(v.double_value),
        raw::ParameterType::STRING => ParamValue::Str(v.string_value.clone()),
        raw::ParameterType::DOUBLE_ARRAY => ParamValue::DoubleArray(v.double_array.clone()),
        raw::ParameterType::INTEGER_ARRAY => {
            ParamValue::DoubleArray(v.int_array.iter().map(|&i| i as f64).collect())
        }
        raw::ParameterType::NOT_SET => {
            return Err("parameters of this node cannot be undeclared".into());
        }
        t => return Err(format!("parameter type {t} is not used by this node")),
    })
}

fn descriptor(s: &ParamSpec) -> raw::ParameterDescriptor {
    let integer = s.kind == ParamKind::Int;
    let numeric = matches!(
        s.kind,
        ParamKind::Int | ParamKind::Double | ParamKind::DoubleArray
    );
    let (lo, hi) = (s.min.unwrap_or(f64::MIN), s.max.unwrap_or(f64::MAX));
    let has_range = numeric && (s.min.is_some() || s.max.is_some());
    let mut constraints = Vec::new();
    if !s.choices.is_empty() {
        constraints.push(format!("one of: {}", s.choices.join(", ")));
    }
    if s.kind == ParamKind::DoubleArray && has_range {
        constraints.push(format!("every element in [{lo}, {hi}]"));
    }
    if !s.runtime {
        constraints.push("read-only at run time: restart the node to change it".into());
    }
    raw::ParameterDescriptor {
        name: s.name.to_string(),
        r#type: kind_code(s.kind),
        description: if s.unit.is_empty() {
            s.doc.trim().to_string()
        } else {
            format!("[{}] {}", s.unit, s.doc.trim())
        },
        additional_constraints: constraints.join("; "),
        read_only: !s.runtime,
        dynamic_typing: false,
        floating_point_range: if has_range && !integer && s.kind == ParamKind::Double {
            vec![raw::FloatingPointRange {
                from_value: lo,
                to_value: hi,
                step: 0.0,
            }]
        } else {
            vec![]
        },
        integer_range: if has_range && integer {
            vec![raw::IntegerRange {
                from_value: lo as i64,
                to_value: hi as i64,
                step: 0,
            }]
        } else {
            vec![]
        },
    }
}

impl ParamState {
    /// Every parameter name, in declaration order, then `use_sim_time`.
    pub fn names() -> Vec<&'static str> {
        Params::specs()
            .iter()
            .map(|s| s.name)
            .chain(std::iter::once(USE_SIM_TIME))
            .collect()
    }

    pub fn get(&self, name: &str) -> Option<ParamValue> {
        if name == USE_SIM_TIME {
            Some(ParamValue::Bool(self.use_sim_time))
        } else {
            self.params.get(name)
        }
    }

    pub fn get_many(&self, names: &[String]) -> Vec<raw::ParameterValue> {
        names
            .iter()
            .map(|n| self.get(n).map_or_else(empty_value, |v| to_ros(&v)))
            .collect()
    }

    pub fn types(&self, names: &[String]) -> Vec<u8> {
        names
            .iter()
            .map(|n| match n.as_str() {
                USE_SIM_TIME => raw::ParameterType::BOOL,
                _ => Params::spec(n).map_or(raw::ParameterType::NOT_SET, |s| kind_code(s.kind)),
            })
            .collect()
    }

    pub fn describe(&self, names: &[String]) -> Vec<raw::ParameterDescriptor> {
        names
            .iter()
            .map(|n| match n.as_str() {
                USE_SIM_TIME => raw::ParameterDescriptor {
                    name: USE_SIM_TIME.into(),
                    r#type: raw::ParameterType::BOOL,
                    description: "Use the /clock topic (rosgraph_msgs/Clock) as the node's time"
                        .into(),
                    additional_constraints: "read-only at run time: restart the node to change it"
                        .into(),
                    read_only: true,
                    dynamic_typing: false,
                    floating_point_range: vec![],
                    integer_range: vec![],
                },
                _ => match Params::spec(n) {
                    Some(s) => descriptor(s),
                    None => raw::ParameterDescriptor {
                        name: n.clone(),
                        r#type: raw::ParameterType::NOT_SET,
                        description: "unknown parameter".into(),
                        additional_constraints: String::new(),
                        read_only: true,
                        dynamic_typing: false,
                        floating_point_range: vec![],
                        integer_range: vec![],
                    },
                },
            })
            .collect()
    }

    /// ListParameters with rclcpp's semantics: without prefixes, names with fewer than `depth`
    /// dots (0 = any depth); with prefixes, names equal to a prefix or below `prefix.` within
    /// `depth` further levels. `prefixes` of the result are the distinct groups of the names.
    pub fn list(&self, prefixes: &[String], depth: u64) -> ListParametersResult {
        let within = |s: &str| depth == 0 || (s.matches('.').count() as u64) < depth;
        let mut out = ListParametersResult {
            names: vec![],
            prefixes: vec![],
        };
        for name in Self::names() {
            let all = prefixes.is_empty() && within(name);
            let by_prefix = prefixes.iter().any(|p| {
                name == p
                    || name
                        .strip_prefix(p.as_str())
                        .and_then(|r| r.strip_prefix('.'))
                        .is_some_and(|r| within(&format!(".{r}")))
            });
            if all || by_prefix {
                out.names.push(name.to_string());
                if let Some((group, _)) = name.rsplit_once('.')
                    && !out.prefixes.iter().any(|g| g == group)
                {
                    out.prefixes.push(group.to_string());
                }
            }
        }
        out
    }

    /// Sets parameters one by one (SetParameters); each result says why a value was refused.
    /// `apply` receives every accepted new parameter set (the pipeline may still refuse it).
    /// Returns the results and the names changed.
    pub fn set_each(
        &mut self,
        items: &[raw::Parameter],
        apply: &mut dyn FnMut(&Params) -> Result<(), String>,
    ) -> (Vec<raw::SetParametersResult>, Vec<String>) {
        let mut changed = Vec::new();
        let results = items
            .iter()
            .map(|p| {
                let r = self.try_set(&[p.clone()], apply);
                if r.is_ok() {
                    changed.push(p.name.clone());
                }
                result(r)
            })
            .collect();
        (results, changed)
    }

    /// Sets all or none (SetParametersAtomically).
    pub fn set_atomically(
        &mut self,
        items: &[raw::Parameter],
        apply: &mut dyn FnMut(&Params) -> Result<(), String>,
    ) -> raw::SetParametersResult {
        result(self.try_set(items, apply))
    }

    fn try_set(
        &mut self,
        items: &[raw::Parameter],
        apply: &mut dyn FnMut(&Params) -> Result<(), String>,
    ) -> Result<(), String> {
        let mut values = Vec::with_capacity(items.len());
        for p in items {
            if p.name == USE_SIM_TIME {
                return Err(format!(
                    "parameter '{USE_SIM_TIME}' is read-only at run time (restart the node to change it)"
                ));
            }
            let spec = Params::spec(&p.name)
                .ok_or_else(|| ParamError::Unknown(p.name.clone()).to_string())?;
            if !spec.runtime {
                return Err(ParamError::ReadOnly(p.name.clone()).to_string());
            }
            values.push((
                p.name.clone(),
                from_ros(&p.value).map_err(|e| format!("parameter '{}': {e}", p.name))?,
            ));
        }
        let mut next = self.params.clone();
        next.set_all(&values).map_err(|e| e.to_string())?;
        if next != self.params {
            apply(&next)?;
            self.params = next;
        }
        Ok(())
    }
}

fn result(r: Result<(), String>) -> raw::SetParametersResult {
    match r {
        Ok(()) => raw::SetParametersResult {
            successful: true,
            reason: String::new(),
        },
        Err(reason) => raw::SetParametersResult {
            successful: false,
            reason,
        },
    }
}

/// The six parameter service servers of a node (each answers Fast DDS and Cyclone DDS
/// clients, [`super::service`]).
pub struct ParamServers {
    get: Service<GetParametersRequest, GetParametersResponse>,
    types: Service<GetParameterTypesRequest, GetParameterTypesResponse>,
    set: Service<SetParametersRequest, SetParametersResponse>,
    set_atomic: Service<SetParametersRequest, SetParametersAtomicallyResponse>,
    list: Service<ListParametersRequest, ListParametersResponse>,
    describe: Service<DescribeParametersRequest, DescribeParametersResponse>,
    events: ros2_client::Publisher<ParameterEvent>,
    fqn: String,
}

/// What one poll of the services did.
#[derive(Debug, Default)]
pub struct PollOutcome {
    /// Names of parameters whose value changed.
    pub changed: Vec<String>,
}

impl ParamServers {
    /// Creates the services under the node's fully qualified name `fqn` (e.g. `/flow_docking`).
    pub fn new(node: &mut Node, fqn: &str) -> anyhow::Result<Self> {
        let name = |s: &str| format!("{fqn}/{s}");
        let pkg = "rcl_interfaces";
        Ok(Self {
            get: Service::new_srv(node, &name("get_parameters"), pkg, "GetParameters")?,
            types: Service::new_srv(node, &name("get_parameter_types"), pkg, "GetParameterTypes")?,
            set: Service::new_srv(node, &name("set_parameters"), pkg, "SetParameters")?,
            set_atomic: Service::new_srv(
                node,
                &name("set_parameters_atomically"),
                pkg,
                "SetParametersAtomically",
            )?,
            list: Service::new_srv(node, &name("list_parameters"), pkg, "ListParameters")?,
            describe: Service::new_srv(
                node,
                &name("describe_parameters"),
                pkg,
                "DescribeParameters",
            )?,
            events: {
                let q = super::qos::parameter_events();
                let topic = super::node::topic::<ParameterEvent>(node, "/parameter_events", &q)?;
                node.create_publisher(&topic, Some(q))?
            },
            fqn: fqn.to_string(),
        })
    }

    fn publish_event(
        &self,
        stamp: crate::msgs::Time,
        new: Vec<raw::Parameter>,
        changed: Vec<raw::Parameter>,
    ) {
        let e = ParameterEvent {
            stamp,
            node: self.fqn.clone(),
            new_parameters: new,
            changed_parameters: changed,
            deleted_parameters: Vec::new(),
        };
        if let Err(err) = self.events.publish(e) {
            log::debug!("/parameter_events publish: {err:?}");
        }
    }

    /// The declarations, as rclcpp announces them at start-up: one event per parameter.
    pub fn announce(&self, state: &ParamState, stamp: crate::msgs::Time) {
        for name in ParamState::names() {
            if let Some(v) = state.get(name) {
                let p = raw::Parameter {
                    name: name.to_string(),
                    value: to_ros(&v),
                };
                self.publish_event(stamp, vec![p], Vec::new());
            }
        }
    }

    /// The current values of `names` as Parameter messages.
    fn values(state: &ParamState, names: &[String]) -> Vec<raw::Parameter> {
        names
            .iter()
            .filter_map(|n| {
                state.get(n).map(|v| raw::Parameter {
                    name: n.clone(),
                    value: to_ros(&v),
                })
            })
            .collect()
    }

    /// Answers every pending request (non-blocking) and sends replies still waiting for
    /// their client; accepted changes are published on `/parameter_events` stamped `stamp`.
    pub fn poll(
        &mut self,
        state: &mut ParamState,
        apply: &mut dyn FnMut(&Params) -> Result<(), String>,
        stamp: crate::msgs::Time,
    ) -> PollOutcome {
        let mut out = PollOutcome::default();
        while let Some((id, req)) = self.get.try_receive() {
            self.get.respond(
                id,
                GetParametersResponse {
                    values: state.get_many(&req.names),
                },
            );
        }
        while let Some((id, req)) = self.types.try_receive() {
            self.types.respond(
                id,
                GetParameterTypesResponse {
                    values: state.types(&req.names),
                },
            );
        }
        while let Some((id, req)) = self.list.try_receive() {
            self.list.respond(
                id,
                ListParametersResponse {
                    result: state.list(&req.prefixes, req.depth),
                },
            );
        }
        while let Some((id, req)) = self.describe.try_receive() {
            self.describe.respond(
                id,
                DescribeParametersResponse {
                    values: state.describe(&req.names),
                },
            );
        }
        while let Some((id, req)) = self.set.try_receive() {
            let (results, changed) = state.set_each(&req.parameter, apply);
            for (p, r) in req.parameter.iter().zip(&results) {
                if r.successful {
                    log::info!("parameter {} set to {:?}", p.name, state.get(&p.name));
                } else {
                    log::warn!("parameter {} not set: {}", p.name, r.reason);
                }
            }
            for name in &changed {
                self.publish_event(
                    stamp,
                    Vec::new(),
                    Self::values(state, std::slice::from_ref(name)),
                );
            }
            out.changed.extend(changed);
            self.set.respond(id, SetParametersResponse { results });
        }
        while let Some((id, req)) = self.set_atomic.try_receive() {
            let result = state.set_atomically(&req.parameter, apply);
            if result.successful {
                let names: Vec<String> = req.parameter.iter().map(|p| p.name.clone()).collect();
                self.publish_event(stamp, Vec::new(), Self::values(state, &names));
                out.changed.extend(names);
            } else {
                log::warn!("parameters not set: {}", result.reason);
            }
            self.set_atomic
                .respond(id, SetParametersAtomicallyResponse { result });
        }
        self.get.poll();
        self.types.poll();
        self.list.poll();
        self.describe.poll();
        self.set.poll();
        self.set_atomic.poll();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(name: &str, v: ParamValue) -> raw::Parameter {
        raw::Parameter {
            name: name.into(),
            value: to_ros(&v),
        }
    }

    #[test]
    fn set_validates_keeps_old_and_reports_reason() {
        let mut s = ParamState {
            params: Params::default(),
            use_sim_time: false,
        };
        let mut applied = Vec::new();
        let mut apply = |q: &Params| {
            applied.push(q.divergence_ref);
            Ok(())
        };
        let (r, changed) = s.set_each(
            &[
                p("divergence_ref", ParamValue::Double(1.0)),
                p("divergence_ref", ParamValue::Double(-3.0)),
                p("gain", ParamValue::Int(2)),
            ],
            &mut apply,
        );
        assert!(r[0].successful && !r[1].successful && r[2].successful);
        assert!(r[1].reason.contains("out of range"), "{}", r[1].reason);
        assert_eq!(s.params.divergence_ref, 1.0);
        assert_eq!(s.params.gain, 2.0, "integer accepted for a double");
        assert_eq!(changed, vec!["divergence_ref", "gain"]);
        assert_eq!(applied, vec![1.0, 1.0]);

        let r = s.set_atomically(
            &[
                p("gain", ParamValue::Double(3.0)),
                p("autostart", ParamValue::Bool(true)),
            ],
            &mut |_| Ok(()),
        );
        assert!(
            !r.successful && r.reason.contains("read-only"),
            "{}",
            r.reason
        );
        assert_eq!(s.params.gain, 2.0, "all or nothing");

        // The pipeline may refuse too: the old value stays.
        let (r, _) = s.set_each(&[p("gain", ParamValue::Double(5.0))], &mut |_| {
            Err("pipeline says no".into())
        });
        assert!(!r[0].successful && r[0].reason == "pipeline says no");
        assert_eq!(s.params.gain, 2.0);
        let (r, _) = s.set_each(&[p(USE_SIM_TIME, ParamValue::Bool(true))], &mut |_| Ok(()));
        assert!(!r[0].successful);
    }

    #[test]
    fn describe_list_and_types_come_from_the_spec_table() {
        let s = ParamState {
            params: Params::default(),
            use_sim_time: false,
        };
        let d = s.describe(&[
            "divergence_ref".into(),
            "foe_lost_frames".into(),
            "autostart".into(),
            "estimator".into(),
            "zzz".into(),
        ]);
        assert_eq!(d[0].r#type, raw::ParameterType::DOUBLE);
        assert_eq!(d[0].floating_point_range.len(), 1);
        assert_eq!(d[0].floating_point_range[0].from_value, 0.01);
        assert!(!d[0].read_only);
        assert_eq!(d[1].integer_range[0].to_value, 10000);
        assert!(d[2].read_only);
        assert!(d[3].additional_constraints.contains("centre"));
        assert_eq!(d[4].r#type, raw::ParameterType::NOT_SET);
        let all = s.list(&[], 0);
        assert_eq!(all.names.len(), Params::specs().len() + 1);
        assert!(all.prefixes.contains(&"patch".to_string()));
        let top = s.list(&[], 1);
        assert!(top.names.iter().all(|n| !n.contains('.')));
        let patch = s.list(&["patch".into()], 0);
        assert!(!patch.names.is_empty() && patch.names.iter().all(|n| n.starts_with("patch.")));
        assert_eq!(
            s.types(&["patch.angles".into(), USE_SIM_TIME.into()]),
            vec![raw::ParameterType::DOUBLE_ARRAY, raw::ParameterType::BOOL]
        );
        let v = s.get_many(&["gain".into(), "nope".into()]);
        assert_eq!(v[0].double_value, Params::default().gain);
        assert_eq!(v[1].ptype, raw::ParameterType::NOT_SET);
    }

    #[test]
    fn integer_array_for_double_array() {
        let v = raw::ParameterValue {
            ptype: raw::ParameterType::INTEGER_ARRAY,
            int_array: vec![45, 135],
            ..empty_value()
        };
        assert_eq!(
            from_ros(&v).unwrap(),
            ParamValue::DoubleArray(vec![45.0, 135.0])
        );
    }
}
