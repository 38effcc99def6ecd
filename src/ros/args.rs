//! The ROS 2 command line (`--ros-args ... --`) and environment, as rcl reads them.
//!
//! Supported: `-p/--param name:=value`, `--params-file FILE` (node sections `/**`, `name`,
//! `/ns/name`, `/**/name`), `-r/--remap [node:]from:=to` with `__ns`, `__node`/`__name`,
//! `--log-level [name:=]level`; environment `ROS_DOMAIN_ID`, `ROS_AUTOMATIC_DISCOVERY_RANGE`
//! (`LOCALHOST`/`OFF` → loopback only) and the older `ROS_LOCALHOST_ONLY=1`.
//! Precedence as in rclcpp: parameter files in order, then `-p` overrides in order.
//! `use_sim_time` (every ROS node has it) is handled here, the rest goes to [`Params`].

use crate::params::{ParamError, ParamValue, Params};

/// Everything the node needs from the command line and environment.
#[derive(Clone, Debug)]
pub struct RosArgs {
    pub params: Params,
    pub use_sim_time: bool,
    /// Base name of the node (default `flow_docking`).
    pub node_name: String,
    /// Namespace, absolute, no trailing slash except for the root `/`.
    pub namespace: String,
    /// Remap rules `(from, to)` as given (already filtered to this node).
    pub remaps: Vec<(String, String)>,
    pub log_level: Option<log::LevelFilter>,
    /// Publish the log on /rosout (`--disable-rosout-logs` turns it off, as in rcl).
    pub rosout_logs: bool,
    pub domain_id: u16,
    /// Discovery and traffic restricted to 127.0.0.1.
    pub localhost_only: bool,
    /// Non-fatal remarks (ignored arguments...), to be logged by the caller.
    pub notes: Vec<String>,
}

/// A command line or environment the node cannot run with.
#[derive(Debug, thiserror::Error)]
pub enum ArgsError {
    #[error("'{0}' expects a value")]
    MissingValue(String),
    #[error("'{arg}': expected name:=value, got '{got}'")]
    NoAssign { arg: String, got: String },
    #[error("unknown argument '{0}' (the node takes only --ros-args ...)")]
    Unknown(String),
    #[error("bad node name '{0}' (letters, digits and '_', not starting with a digit)")]
    NodeName(String),
    #[error("bad namespace '{0}' (absolute, e.g. /robot1)")]
    Namespace(String),
    #[error("bad log level '{0}' (debug, info, warn, error, fatal, unset)")]
    LogLevel(String),
    #[error("ROS_DOMAIN_ID='{0}' is not an integer in 0..=232")]
    DomainId(String),
    #[error("params file {path}: {err}")]
    ParamsFile { path: String, err: String },
    #[error(transparent)]
    Param(#[from] ParamError),
}

/// Default base name of the node.
pub const DEFAULT_NODE_NAME: &str = "flow_docking";

/// A parameter source of the command line.
#[derive(Clone, Debug)]
enum Source {
    File(String),
    Param(String, String),
}

/// The parameters of an offline command (`replay`, `bench --sequence`): `params_file` then the
/// trailing `--ros-args …` (`-p name:=value`, `--params-file F`), by the node's parser and rules
/// (unknown keys warned); no environment (no DDS). An argument before `--ros-args` is an error.
pub fn params_from_cli(
    params_file: Option<&std::path::Path>,
    ros_args: &[String],
) -> anyhow::Result<Params> {
    if let Some(first) = ros_args.first().filter(|f| *f != "--ros-args") {
        anyhow::bail!("unexpected argument {first:?} (ROS 2 arguments go after --ros-args)");
    }
    let mut ros = vec!["--ros-args".to_string()];
    if let Some(f) = params_file {
        ros.extend(["--params-file".to_string(), f.display().to_string()]);
    }
    ros.extend(ros_args.iter().cloned());
    let parsed = RosArgs::parse(&ros, &|_| None, Params::default())?;
    for n in &parsed.notes {
        log::warn!("{n}");
    }
    Ok(parsed.params)
}

impl RosArgs {
    /// Parses the arguments after the subcommand (`flow_docking run <args>`) with the process
    /// environment.
    pub fn from_env_and_args(args: &[String]) -> Result<Self, ArgsError> {
        Self::parse(args, &|k| std::env::var(k).ok(), Params::default())
    }

    /// Parses `args` (which may contain several `--ros-args ... [--]` sections) with `env` as the
    /// environment, starting from `base` parameters.
    pub fn parse(
        args: &[String],
        env: &dyn Fn(&str) -> Option<String>,
        base: Params,
    ) -> Result<Self, ArgsError> {
        let mut notes = Vec::new();
        // Parameter files and `-p` in command-line order: rcl applies them so, the later wins.
        let mut sources: Vec<Source> = Vec::new();
        let mut raw_remaps: Vec<String> = Vec::new();
        let mut log_level = None;
        let mut rosout_logs = true;

        let mut in_ros = false;
        let mut i = 0;
        let value = |i: usize, flag: &str| -> Result<String, ArgsError> {
            args.get(i + 1)
                .cloned()
                .ok_or_else(|| ArgsError::MissingValue(flag.to_string()))
        };
        while i < args.len() {
            let a = args[i].as_str();
            if a == "--ros-args" {
                in_ros = true;
                i += 1;
                continue;
            }
            if a == "--" {
                in_ros = false;
                i += 1;
                continue;
            }
            if !in_ros {
                return Err(ArgsError::Unknown(a.to_string()));
            }
            match a {
                "-p" | "--param" => {
                    let v = value(i, a)?;
                    let (n, t) = split_assign(a, &v)?;
                    sources.push(Source::Param(n, t));
                    i += 2;
                }
                "--params-file" => {
                    sources.push(Source::File(value(i, a)?));
                    i += 2;
                }
                "-r" | "--remap" => {
                    raw_remaps.push(value(i, a)?);
                    i += 2;
                }
                "--log-level" => {
                    let v = value(i, a)?;
                    // `name:=level` sets a logger's level; we have one logger tree: take it.
                    let lvl = v.rsplit_once(":=").map_or(v.as_str(), |(_, l)| l);
                    log_level = Some(parse_level(lvl)?);
                    i += 2;
                }
                "-e" | "--enclave" | "--log-config-file" | "--log-file-name" => {
                    notes.push(format!("ignored ROS argument {a} {}", value(i, a)?));
                    i += 2;
                }
                "--enable-rosout-logs" => {
                    rosout_logs = true;
                    i += 1;
                }
                "--disable-rosout-logs" => {
                    rosout_logs = false;
                    i += 1;
                }
                "--enable-stdout-logs"
                | "--disable-stdout-logs"
                | "--enable-external-lib-logs"
                | "--disable-external-lib-logs" => {
                    notes.push(format!("ignored ROS argument {a}"));
                    i += 1;
                }
                _ => return Err(ArgsError::Unknown(a.to_string())),
            }
        }

        // Node name and namespace first: params files and node-specific remaps depend on them.
        let mut node_name = DEFAULT_NODE_NAME.to_string();
        let mut namespace = "/".to_string();
        // Node-specific rules (`node:from:=to`) are matched against the name before __node.
        let original_name = node_name.clone();
        let mut remaps = Vec::new();
        for r in &raw_remaps {
            let (lhs, to) = split_assign("-r", r)?;
            let (target, from) = match lhs.split_once(':') {
                Some((n, f)) => (Some(n.to_string()), f.to_string()),
                None => (None, lhs),
            };
            if target.as_deref().is_some_and(|n| n != original_name) {
                continue;
            }
            match from.as_str() {
                "__node" | "__name" => node_name = to,
                "__ns" => namespace = to,
                _ => remaps.push((from, to)),
            }
        }
        if !valid_token(&node_name) {
            return Err(ArgsError::NodeName(node_name));
        }
        namespace = normalise_namespace(&namespace).ok_or(ArgsError::Namespace(namespace))?;

        let mut params = base;
        let mut use_sim_time = false;
        for source in &sources {
            match source {
                Source::File(path) => {
                    let text =
                        std::fs::read_to_string(path).map_err(|e| ArgsError::ParamsFile {
                            path: path.clone(),
                            err: e.to_string(),
                        })?;
                    let (text, sim) =
                        take_use_sim_time(&text, &node_name, &namespace).map_err(|err| {
                            ArgsError::ParamsFile {
                                path: path.clone(),
                                err,
                            }
                        })?;
                    if let Some(s) = sim {
                        use_sim_time = s;
                    }
                    let warnings =
                        params
                            .apply_yaml(&text, &node_name, &namespace)
                            .map_err(|e| ArgsError::ParamsFile {
                                path: path.clone(),
                                err: e.to_string(),
                            })?;
                    notes.extend(warnings.into_iter().map(|w| format!("{path}: {w}")));
                }
                Source::Param(name, text) if name == "use_sim_time" => {
                    use_sim_time = match Params::parse_value(name, text)? {
                        ParamValue::Bool(b) => b,
                        other => {
                            return Err(ParamError::Type {
                                name: name.clone(),
                                expected: "bool",
                                got: other.to_string(),
                            }
                            .into());
                        }
                    };
                }
                Source::Param(name, _) if Params::spec(name).is_none() => {
                    notes.push(format!("-p {}", Params::unknown_note(name)));
                }
                Source::Param(name, text) => {
                    let v = Params::parse_value(name, text)?;
                    params.set(name, &v)?;
                }
            }
        }

        let domain_id = match env("ROS_DOMAIN_ID")
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
        {
            None => 0,
            Some(s) => s
                .parse::<u16>()
                .ok()
                .filter(|d| *d <= 232)
                .ok_or(ArgsError::DomainId(s))?,
        };
        let localhost_only = match env("ROS_AUTOMATIC_DISCOVERY_RANGE")
            .as_deref()
            .map(str::trim)
        {
            Some("LOCALHOST") => true,
            Some("OFF") => {
                notes.push(
                    "ROS_AUTOMATIC_DISCOVERY_RANGE=OFF: discovery restricted to localhost".into(),
                );
                true
            }
            Some("SUBNET") | Some("SYSTEM_DEFAULT") => false,
            Some(other) if !other.is_empty() => {
                notes.push(format!(
                    "unknown ROS_AUTOMATIC_DISCOVERY_RANGE '{other}', using SUBNET"
                ));
                false
            }
            _ => env("ROS_LOCALHOST_ONLY").as_deref().map(str::trim) == Some("1"),
        };
        if env("ROS_STATIC_PEERS").is_some_and(|s| !s.trim().is_empty()) {
            notes.push("ROS_STATIC_PEERS is not supported by this node and is ignored".into());
        }

        Ok(Self {
            params,
            use_sim_time,
            node_name,
            namespace,
            remaps,
            log_level,
            rosout_logs,
            domain_id,
            localhost_only,
            notes,
        })
    }

    /// Fully qualified node name, e.g. `/robot1/flow_docking`.
    pub fn fully_qualified_name(&self) -> String {
        join(&self.namespace, &self.node_name)
    }

    /// Resolves a topic or service name as rcl does: `~` is the node's private namespace,
    /// relative names go under the node's namespace, then the first matching remap rule wins
    /// (rules are compared fully resolved).
    pub fn resolve(&self, name: &str) -> String {
        let fq = expand(name, &self.namespace, &self.node_name);
        for (from, to) in &self.remaps {
            if expand(from, &self.namespace, &self.node_name) == fq {
                return expand(to, &self.namespace, &self.node_name);
            }
        }
        fq
    }
}

fn expand(name: &str, ns: &str, node: &str) -> String {
    let fq = if name == "~" {
        join(ns, node)
    } else if let Some(rest) = name.strip_prefix("~/") {
        format!("{}/{}", join(ns, node), rest)
    } else if name.starts_with('/') {
        name.to_string()
    } else {
        join(ns, name)
    };
    fq.trim_end_matches('/').to_string()
}

fn join(ns: &str, name: &str) -> String {
    if ns == "/" {
        format!("/{name}")
    } else {
        format!("{ns}/{name}")
    }
}

fn split_assign(arg: &str, s: &str) -> Result<(String, String), ArgsError> {
    s.split_once(":=")
        .filter(|(n, _)| !n.is_empty())
        .map(|(n, v)| (n.to_string(), v.to_string()))
        .ok_or_else(|| ArgsError::NoAssign {
            arg: arg.to_string(),
            got: s.to_string(),
        })
}

fn valid_token(s: &str) -> bool {
    let mut c = s.chars();
    matches!(c.next(), Some(f) if f.is_ascii_alphabetic() || f == '_')
        && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn normalise_namespace(ns: &str) -> Option<String> {
    let ns = if ns.starts_with('/') {
        ns.to_string()
    } else {
        format!("/{ns}")
    };
    let trimmed = ns.trim_end_matches('/');
    if trimmed.is_empty() {
        return Some("/".into());
    }
    trimmed[1..]
        .split('/')
        .all(valid_token)
        .then(|| trimmed.to_string())
}

fn parse_level(s: &str) -> Result<log::LevelFilter, ArgsError> {
    Ok(match s.to_ascii_lowercase().as_str() {
        "debug" => log::LevelFilter::Debug,
        "info" => log::LevelFilter::Info,
        "warn" | "warning" => log::LevelFilter::Warn,
        "error" | "fatal" => log::LevelFilter::Error,
        "unset" => log::LevelFilter::Info,
        _ => return Err(ArgsError::LogLevel(s.to_string())),
    })
}

/// Removes `use_sim_time` from the node's sections of a params file (it is not one of
/// [`Params`]) and returns it separately.
fn take_use_sim_time(text: &str, node: &str, ns: &str) -> Result<(String, Option<bool>), String> {
    let mut doc: serde_yaml::Value = serde_yaml::from_str(text).map_err(|e| e.to_string())?;
    let fq = join(ns, node);
    let mut found = None;
    if let Some(map) = doc.as_mapping_mut() {
        for (k, v) in map.iter_mut() {
            let key = k.as_str().unwrap_or_default();
            let ours = key == "/**"
                || key == node
                || key == format!("/{node}")
                || key == fq
                || key == format!("/**/{node}");
            if !ours {
                continue;
            }
            if let Some(p) = v
                .get_mut("ros__parameters")
                .and_then(|p| p.as_mapping_mut())
                && let Some(sim) = p.remove("use_sim_time")
            {
                found = Some(
                    sim.as_bool()
                        .ok_or_else(|| format!("use_sim_time must be a bool, got {sim:?}"))?,
                );
            }
        }
    }
    let out = if found.is_some() {
        serde_yaml::to_string(&doc).map_err(|e| e.to_string())?
    } else {
        text.to_string()
    };
    Ok((out, found))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str], env: &[(&str, &str)]) -> Result<RosArgs, ArgsError> {
        let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        let env: Vec<(String, String)> = env
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        RosArgs::parse(
            &args,
            &|k| env.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone()),
            Params::default(),
        )
    }

    #[test]
    fn defaults() {
        let a = parse(&[], &[]).unwrap();
        assert_eq!(a.fully_qualified_name(), "/flow_docking");
        assert_eq!(a.domain_id, 0);
        assert!(!a.localhost_only);
        assert_eq!(a.params, Params::default());
        assert_eq!(a.resolve("~/tau"), "/flow_docking/tau");
        assert_eq!(a.resolve("cmd_vel"), "/cmd_vel");
    }

    #[test]
    fn params_remaps_namespace_and_name() {
        let a = parse(
            &[
                "--ros-args",
                "-p",
                "gain:=2",
                "-p",
                "use_sim_time:=true",
                "-r",
                "__ns:=/robot1",
                "-r",
                "__node:=dock",
                "-r",
                "/camera/image_raw:=/front/image",
                "-r",
                "cmd_vel:=base/cmd_vel",
                "-r",
                "other:x:=y",
                "--log-level",
                "debug",
                "--",
            ],
            &[
                ("ROS_DOMAIN_ID", "42"),
                ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
            ],
        )
        .unwrap();
        assert_eq!(a.params.gain, 2.0);
        assert!(a.use_sim_time);
        assert_eq!(a.fully_qualified_name(), "/robot1/dock");
        assert_eq!(a.resolve("~/status"), "/robot1/dock/status");
        assert_eq!(a.resolve("/camera/image_raw"), "/front/image");
        // Relative names resolve in the namespace, on both sides of the rule.
        assert_eq!(a.resolve("cmd_vel"), "/robot1/base/cmd_vel");
        assert_eq!(a.resolve("x"), "/robot1/x", "rule for another node ignored");
        assert_eq!(a.log_level, Some(log::LevelFilter::Debug));
        assert_eq!(a.domain_id, 42);
        assert!(a.localhost_only);
    }

    #[test]
    fn localhost_env_variants() {
        assert!(
            parse(&[], &[("ROS_LOCALHOST_ONLY", "1")])
                .unwrap()
                .localhost_only
        );
        // The newer variable wins over the old one.
        assert!(
            !parse(
                &[],
                &[
                    ("ROS_LOCALHOST_ONLY", "1"),
                    ("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
                ]
            )
            .unwrap()
            .localhost_only
        );
        assert!(matches!(
            parse(&[], &[("ROS_DOMAIN_ID", "300")]),
            Err(ArgsError::DomainId(_))
        ));
        assert!(matches!(
            parse(&[], &[("ROS_DOMAIN_ID", "x")]),
            Err(ArgsError::DomainId(_))
        ));
    }

    #[test]
    fn params_file_then_overrides() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.yaml");
        std::fs::write(
            &f,
            "/**:\n  ros__parameters:\n    use_sim_time: true\n    gain: 3.0\n    max_speed: 0.3\n",
        )
        .unwrap();
        let fs = f.to_str().unwrap();
        // Command-line order, as rcl: the later source wins.
        let a = parse(&["--ros-args", "-p", "gain:=1.5", "--params-file", fs], &[]).unwrap();
        assert_eq!(a.params.gain, 3.0, "the file after -p wins");
        assert_eq!(a.params.max_speed, 0.3);
        assert!(a.use_sim_time);
        let a = parse(&["--ros-args", "--params-file", fs, "-p", "gain:=1.5"], &[]).unwrap();
        assert_eq!(a.params.gain, 1.5, "-p after the file wins");
        // A robot-wide file with other nodes' keys: ignored with a note, not an error.
        let g = dir.path().join("robot.yaml");
        std::fs::write(
            &g,
            "/**:\n  ros__parameters:\n    wheel_radius: 0.05\n    gian: 2.0\n    gain: 0.7\n",
        )
        .unwrap();
        let a = parse(&["--ros-args", "--params-file", g.to_str().unwrap()], &[]).unwrap();
        assert_eq!(a.params.gain, 0.7);
        assert!(
            a.notes.iter().any(|n| n.contains("'wheel_radius' ignored")),
            "{:?}",
            a.notes
        );
        assert!(
            a.notes.iter().any(|n| n.contains("did you mean 'gain'")),
            "{:?}",
            a.notes
        );
    }

    #[test]
    fn errors_are_typed() {
        assert!(matches!(
            parse(&["--ros-args", "-p", "gain"], &[]),
            Err(ArgsError::NoAssign { .. })
        ));
        assert!(matches!(
            parse(&["--ros-args", "-p"], &[]),
            Err(ArgsError::MissingValue(_))
        ));
        assert!(matches!(
            parse(&["--ros-args", "-p", "gain:=-1"], &[]),
            Err(ArgsError::Param(ParamError::Range { .. }))
        ));
        // An unknown -p is ignored with a note (rclcpp ignores overrides it never declares).
        let a = parse(&["--ros-args", "-p", "nope:=1", "-p", "gian:=1.0"], &[]).unwrap();
        assert_eq!(a.notes.len(), 2, "{:?}", a.notes);
        assert!(a.notes[1].contains("did you mean 'gain'"), "{:?}", a.notes);
        assert_eq!(a.params, Params::default());
        assert!(matches!(
            parse(&["--bogus"], &[]),
            Err(ArgsError::Unknown(_))
        ));
        assert!(matches!(
            parse(&["--ros-args", "-r", "__node:=1x"], &[]),
            Err(ArgsError::NodeName(_))
        ));
        assert!(matches!(
            parse(&["--ros-args", "-r", "__ns:=/a//b"], &[]),
            Err(ArgsError::Namespace(_))
        ));
        assert!(matches!(
            parse(&["--ros-args", "--params-file", "/nonexistent.yaml"], &[]),
            Err(ArgsError::ParamsFile { .. })
        ));
    }
}
