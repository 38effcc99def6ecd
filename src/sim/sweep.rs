//! Parameter sweeps for tuning (`flow_docking simulate --sweep NAME=SPEC …`).
//!
//! A sweep is a grid: every combination of the values of each swept axis is one *setting*,
//! and every setting runs the same randomized trials (the batch seed, hence trial `i`'s seed,
//! is the same for all: common random numbers, so settings are compared on the same
//! approaches and a difference between two settings is the settings', not the dice's).
//!
//! An axis is any parameter of the node (`divergence_ref`, `gain`, `min_drive_speed`, …) or
//! one of the simulated world's options ([`WORLD_KEYS`]: the base's deadband and static
//! friction, image noise, wall slant, …). Values are a list `a,b,c` or an inclusive range
//! `start:stop:step`.
//!
//! # The recommendation
//! Among the settings with no collision, no abort and no timeout, the one with the smallest
//! worst stop error |range − stand-off| (the stand-off is measured along the heading from the
//! bumper's centre, which is what the stand-off rule controls); ties (within 1 mm) go to the
//! shorter mean time to dock. No setting qualifies → no recommendation.

use serde::Serialize;

use super::trials::Summary;

/// Options of the simulated world that can be swept (the `simulate` options of the same
/// name, with `-` for `_`).
pub const WORLD_KEYS: &[&str] = &[
    "deadband",
    "static_friction",
    "image_noise",
    "wall_slant",
    "heading",
    "jitter",
    "fps",
    "base_lag",
];

/// Two settings whose worst stop errors differ by less than this tie (m).
pub const TIE_M: f64 = 0.001;

/// One swept name and its values, as written.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Axis {
    pub name: String,
    pub values: Vec<String>,
}

/// Parses `NAME=a,b,c` or `NAME=start:stop:step` (inclusive; step > 0).
pub fn parse_axis(spec: &str) -> anyhow::Result<Axis> {
    let (name, values) = spec.split_once('=').ok_or_else(|| {
        anyhow::anyhow!("--sweep expects NAME=a,b,c or NAME=start:stop:step, got {spec:?}")
    })?;
    let name = name.trim().replace('-', "_");
    if name.is_empty() {
        anyhow::bail!("--sweep {spec:?}: no name");
    }
    let values = values.trim();
    let parts: Vec<&str> = values.split(':').collect();
    let values = match parts.as_slice() {
        [a, b, step] => {
            let num = |t: &str| -> anyhow::Result<f64> {
                let v: f64 = t
                    .trim()
                    .parse()
                    .map_err(|_| anyhow::anyhow!("--sweep {name}: {t:?} is not a number"))?;
                if !v.is_finite() {
                    anyhow::bail!("--sweep {name}: {t:?} is not finite");
                }
                Ok(v)
            };
            let (a, b, step) = (num(a)?, num(b)?, num(step)?);
            if step <= 0.0 || b < a {
                anyhow::bail!("--sweep {name}={values}: need start ≤ stop and step > 0");
            }
            let n = ((b - a) / step + 1e-9).floor() as usize + 1;
            if n > 1000 {
                anyhow::bail!("--sweep {name}={values}: {n} values (at most 1000)");
            }
            (0..n).map(|i| format_number(a + i as f64 * step)).collect()
        }
        [_] => values
            .split(',')
            .map(|v| v.trim().to_string())
            .filter(|v| !v.is_empty())
            .collect::<Vec<_>>(),
        _ => anyhow::bail!("--sweep {name}={values}: a range is start:stop:step"),
    };
    if values.is_empty() {
        anyhow::bail!("--sweep {spec:?}: no values");
    }
    Ok(Axis { name, values })
}

/// Shortest decimal form of a range value (0.1 + 2·0.1 prints 0.3, not 0.30000000000000004).
fn format_number(x: f64) -> String {
    let r = (x * 1e9).round() / 1e9;
    let s = format!("{r}");
    if s == "-0" { "0".into() } else { s }
}

/// Every combination of the axes' values, the first axis varying slowest.
pub fn grid(axes: &[Axis]) -> Vec<Vec<(String, String)>> {
    let mut out: Vec<Vec<(String, String)>> = vec![Vec::new()];
    for axis in axes {
        out = out
            .into_iter()
            .flat_map(|prefix| {
                axis.values.iter().map(move |v| {
                    let mut s = prefix.clone();
                    s.push((axis.name.clone(), v.clone()));
                    s
                })
            })
            .collect();
    }
    out
}

/// What one setting achieved (over all its trials).
#[derive(Clone, Debug, Serialize)]
pub struct SettingResult {
    /// (name, value) of each swept axis; empty for the defaults.
    pub setting: Vec<(String, String)>,
    pub trials: usize,
    pub docked: usize,
    pub collisions: usize,
    pub aborted: usize,
    pub abort_reasons: std::collections::BTreeMap<String, usize>,
    pub timeouts: usize,
    /// Signed stop error of the range over docked trials (m): mean, σ, and the worst |error|.
    pub stop_error_mean_m: f64,
    pub stop_error_std_m: f64,
    pub stop_error_worst_m: f64,
    pub time_to_dock_mean_s: f64,
    pub peak_speed_mps: f64,
    pub peak_decel_mps2: f64,
    /// Share of approaching commands the limits (or min_drive_speed) changed.
    pub limited_share: f64,
    pub wall_time_s: f64,
}

impl SettingResult {
    pub fn of(setting: Vec<(String, String)>, s: &Summary) -> Self {
        let e = &s.stop_range_error_m;
        let worst = if e.n == 0 {
            f64::NAN
        } else {
            e.max.abs().max(e.min.abs())
        };
        Self {
            setting,
            trials: s.trials,
            docked: s.docked,
            collisions: s.collisions,
            aborted: s.aborted,
            abort_reasons: s.abort_reasons.clone(),
            timeouts: s.timeouts,
            stop_error_mean_m: e.mean,
            stop_error_std_m: e.std,
            stop_error_worst_m: worst,
            time_to_dock_mean_s: s.time_to_dock_s.mean,
            peak_speed_mps: s.peak_speed_mps.max,
            peak_decel_mps2: s.peak_decel_mps2.max,
            limited_share: s.limited_commands as f64 / s.approaching_commands.max(1) as f64,
            wall_time_s: s.wall_time_s,
        }
    }

    /// Collisions, aborts and timeouts.
    pub fn failures(&self) -> usize {
        self.collisions + self.aborted + self.timeouts
    }

    /// Meets the recommendation's hard constraints (module docs).
    pub fn qualifies(&self) -> bool {
        self.failures() == 0 && self.docked > 0 && self.stop_error_worst_m.is_finite()
    }

    /// `name=value, …` (or "defaults").
    pub fn label(&self) -> String {
        if self.setting.is_empty() {
            "defaults".into()
        } else {
            self.setting
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect::<Vec<_>>()
                .join(", ")
        }
    }
}

/// Orders settings from best to worst without ties: fewer failures, then a smaller worst stop
/// error, then a shorter time to dock; a missing figure ranks last.
pub fn compare(a: &SettingResult, b: &SettingResult) -> std::cmp::Ordering {
    let nan_last = |x: f64| if x.is_finite() { x } else { f64::INFINITY };
    a.failures()
        .cmp(&b.failures())
        .then_with(|| nan_last(a.stop_error_worst_m).total_cmp(&nan_last(b.stop_error_worst_m)))
        .then_with(|| nan_last(a.time_to_dock_mean_s).total_cmp(&nan_last(b.time_to_dock_mean_s)))
}

/// The recommended setting (module docs), by index: among the qualifying settings, those
/// whose worst stop error is within [`TIE_M`] of the smallest one, the shortest mean time to
/// dock (then the earliest in grid order).
pub fn recommend(results: &[SettingResult]) -> Option<usize> {
    let q: Vec<usize> = (0..results.len())
        .filter(|&i| results[i].qualifies())
        .collect();
    let best = q
        .iter()
        .map(|&i| results[i].stop_error_worst_m)
        .fold(f64::INFINITY, f64::min);
    q.into_iter()
        .filter(|&i| results[i].stop_error_worst_m <= best + TIE_M)
        .min_by(|&i, &j| {
            results[i]
                .time_to_dock_mean_s
                .total_cmp(&results[j].time_to_dock_mean_s)
                .then(i.cmp(&j))
        })
}

/// The worst setting by [`compare`], by index.
pub fn worst(results: &[SettingResult]) -> Option<usize> {
    (0..results.len()).max_by(|&i, &j| compare(&results[i], &results[j]).then(j.cmp(&i)))
}

/// The criterion, as printed beside the recommendation.
pub const CRITERION: &str = "0 collisions, 0 aborts and 0 timeouts; of those, the settings whose \
     worst |stop error| (bumper centre along the heading − stand-off) is within 1 mm of the \
     smallest; of those, the shortest mean time to dock";

#[cfg(test)]
mod tests {
    use super::*;

    fn result(failures: usize, worst: f64, time: f64) -> SettingResult {
        SettingResult {
            setting: vec![("gain".into(), format!("{worst}/{time}"))],
            trials: 10,
            docked: 10 - failures,
            collisions: failures,
            aborted: 0,
            abort_reasons: Default::default(),
            timeouts: 0,
            stop_error_mean_m: 0.0,
            stop_error_std_m: 0.0,
            stop_error_worst_m: worst,
            time_to_dock_mean_s: time,
            peak_speed_mps: 0.3,
            peak_decel_mps2: 1.0,
            limited_share: 0.0,
            wall_time_s: 1.0,
        }
    }

    #[test]
    fn axes_parse_lists_and_inclusive_ranges() {
        let a = parse_axis("divergence_ref=0.3:1.2:0.1").unwrap();
        assert_eq!(a.name, "divergence_ref");
        assert_eq!(
            a.values,
            [
                "0.3", "0.4", "0.5", "0.6", "0.7", "0.8", "0.9", "1", "1.1", "1.2"
            ]
        );
        let b = parse_axis("gain=0.1, 0.2,0.3,0.5").unwrap();
        assert_eq!(b.values, ["0.1", "0.2", "0.3", "0.5"]);
        assert_eq!(
            parse_axis("static-friction=0:0.1:0.05").unwrap().name,
            "static_friction"
        );
        for bad in [
            "gain",
            "=1,2",
            "gain=",
            "gain=1:0:0.1",
            "gain=0:1:0",
            "gain=a:1:0.1",
            "g=1:2",
        ] {
            assert!(parse_axis(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn grid_is_the_cartesian_product_first_axis_slowest() {
        let g = grid(&[parse_axis("a=1,2").unwrap(), parse_axis("b=x,y,z").unwrap()]);
        assert_eq!(g.len(), 6);
        assert_eq!(g[0], [("a".into(), "1".into()), ("b".into(), "x".into())]);
        assert_eq!(g[2], [("a".into(), "1".into()), ("b".into(), "z".into())]);
        assert_eq!(g[3], [("a".into(), "2".into()), ("b".into(), "x".into())]);
        assert_eq!(grid(&[]), vec![Vec::<(String, String)>::new()]);
    }

    #[test]
    fn recommendation_follows_the_criterion() {
        let r = vec![
            result(1, 0.001, 5.0),    // a collision: never recommended, however precise
            result(0, 0.008, 9.0),    // qualifies, worst error 8 mm
            result(0, 0.0085, 7.0),   // ties with the previous (< 1 mm): faster, so best
            result(0, 0.02, 4.0),     // qualifies, fastest but 2 cm worst
            result(0, f64::NAN, 1.0), // nothing docked
        ];
        assert_eq!(recommend(&r), Some(2));
        assert_eq!(worst(&r), Some(0));
        assert_eq!(recommend(&r[..1]), None);
        // Outside the tie the smaller worst error wins regardless of time.
        let r = vec![result(0, 0.004, 20.0), result(0, 0.006, 5.0)];
        assert_eq!(recommend(&r), Some(0));
        // The tie is measured from the smallest worst error, not pairwise: all three are
        // within 1 mm of 3.7 mm, so the fastest wins (pairwise, 3.7 ~ 4.3 and 4.3 ~ 4.5 but
        // 3.7 !~ 4.8 would depend on the order).
        let r = vec![
            result(0, 0.0037, 9.96),
            result(0, 0.0043, 8.11),
            result(0, 0.0046, 7.0),
            result(0, 0.0048, 1.0),
        ];
        assert_eq!(recommend(&r), Some(2));
    }
}
