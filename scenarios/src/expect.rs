//! The `[expect]` section: pass/fail bounds on a closed-loop run's metrics, so that CI can fly a
//! scenario and fail when the tracker gets worse.

use serde::{Deserialize, Serialize};

use crate::Problem;

/// Bounds a closed-loop run must meet; every bound is optional and absent ones are not checked.
/// Fractions are in [0, 1]; distances in millimetres.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExpectSpec {
    /// Least SR-5 over all frames (share of frames with position error under 5 mm).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sr5_min: Option<f64>,
    /// Least SR-10 over all frames.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sr10_min: Option<f64>,
    /// Least SR-5 over the non-degraded frames ("filtered").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub filtered_sr5_min: Option<f64>,
    /// Largest mean position error over all frames, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ate_mean_max_mm: Option<f64>,
    /// Largest RMSE of the position error over all frames, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ate_rmse_max_mm: Option<f64>,
    /// Least number of re-initialisations (to check that a stress case does trigger one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reinit_min: Option<usize>,
    /// Most re-initialisations.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reinit_max: Option<usize>,
    /// Least share of degradation events after which the error came back under 5 mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recovered_min: Option<f64>,
    /// Most frames any recovery may take (frames from the end of a degradation to the first
    /// frame back under 5 mm); an event never recovered misses this bound.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recovery_frames_max: Option<usize>,
}

/// The figures an expectation is checked against.
#[derive(Clone, Debug, PartialEq)]
pub struct Observed {
    /// SR-5, all frames.
    pub sr5: f64,
    /// SR-10, all frames.
    pub sr10: f64,
    /// SR-5, non-degraded frames (`None` when every frame is degraded).
    pub filtered_sr5: Option<f64>,
    /// Mean position error, mm.
    pub ate_mean_mm: f64,
    /// RMSE of the position error, mm.
    pub ate_rmse_mm: f64,
    /// Re-initialisations.
    pub reinit_count: usize,
    /// Frames to recover after each degradation event (`None` = never recovered).
    pub recovery_frames: Vec<Option<usize>>,
}

/// One bound that a run missed: which, what it was, what the run gave.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Miss {
    /// The `[expect]` key.
    pub field: String,
    /// The bound, as text.
    pub bound: String,
    /// The run's figure, as text.
    pub observed: String,
}

fn fraction(field: &str, v: Option<f64>) -> Result<(), Problem> {
    match v {
        Some(x) if !(x.is_finite() && (0.0..=1.0).contains(&x)) => Err(Problem::OutOfRange {
            field: format!("expect.{field}"),
            value: x.to_string(),
            allowed: "a fraction from 0 to 1".to_owned(),
        }),
        _ => Ok(()),
    }
}

fn distance(field: &str, v: Option<f64>) -> Result<(), Problem> {
    match v {
        Some(x) if !(x.is_finite() && x > 0.0) => Err(Problem::OutOfRange {
            field: format!("expect.{field}"),
            value: x.to_string(),
            allowed: "a distance above 0 mm".to_owned(),
        }),
        _ => Ok(()),
    }
}

impl ExpectSpec {
    /// Checks the ranges: fractions in [0, 1], distances above 0, `reinit_min <= reinit_max`.
    pub fn validate(&self) -> Result<(), Problem> {
        fraction("sr5_min", self.sr5_min)?;
        fraction("sr10_min", self.sr10_min)?;
        fraction("filtered_sr5_min", self.filtered_sr5_min)?;
        fraction("recovered_min", self.recovered_min)?;
        distance("ate_mean_max_mm", self.ate_mean_max_mm)?;
        distance("ate_rmse_max_mm", self.ate_rmse_max_mm)?;
        if let (Some(lo), Some(hi)) = (self.reinit_min, self.reinit_max)
            && lo > hi
        {
            return Err(Problem::OutOfRange {
                field: "expect.reinit_min".to_owned(),
                value: lo.to_string(),
                allowed: format!("at most expect.reinit_max = {hi}"),
            });
        }
        Ok(())
    }

    /// Every bound the observed figures miss, in the order of the fields.
    pub fn check(&self, o: &Observed) -> Vec<Miss> {
        let mut misses = Vec::new();
        let mut at_least = |field: &str, bound: Option<f64>, value: Option<f64>| {
            if let Some(b) = bound {
                match value {
                    Some(v) if v >= b => {}
                    _ => misses.push(Miss {
                        field: field.to_owned(),
                        bound: format!(">= {b}"),
                        observed: value.map_or_else(|| "none".to_owned(), |v| format!("{v:.4}")),
                    }),
                }
            }
        };
        at_least("sr5_min", self.sr5_min, Some(o.sr5));
        at_least("sr10_min", self.sr10_min, Some(o.sr10));
        at_least("filtered_sr5_min", self.filtered_sr5_min, o.filtered_sr5);
        let events = o.recovery_frames.len();
        let recovered = o.recovery_frames.iter().flatten().count();
        let share = if events == 0 {
            1.0
        } else {
            recovered as f64 / events as f64
        };
        at_least("recovered_min", self.recovered_min, Some(share));
        let mut at_most = |field: &str, bound: Option<f64>, value: f64| {
            if let Some(b) = bound
                && value > b
            {
                misses.push(Miss {
                    field: field.to_owned(),
                    bound: format!("<= {b}"),
                    observed: format!("{value:.4}"),
                });
            }
        };
        at_most("ate_mean_max_mm", self.ate_mean_max_mm, o.ate_mean_mm);
        at_most("ate_rmse_max_mm", self.ate_rmse_max_mm, o.ate_rmse_mm);
        at_most(
            "reinit_max",
            self.reinit_max.map(|m| m as f64),
            o.reinit_count as f64,
        );
        if let Some(lo) = self.reinit_min
            && o.reinit_count < lo
        {
            misses.push(Miss {
                field: "reinit_min".to_owned(),
                bound: format!(">= {lo}"),
                observed: o.reinit_count.to_string(),
            });
        }
        if let Some(max) = self.recovery_frames_max {
            let worst = o
                .recovery_frames
                .iter()
                .map(|r| r.unwrap_or(usize::MAX))
                .max();
            if let Some(w) = worst
                && w > max
            {
                misses.push(Miss {
                    field: "recovery_frames_max".to_owned(),
                    bound: format!("<= {max}"),
                    observed: if w == usize::MAX {
                        "an event never recovered".to_owned()
                    } else {
                        w.to_string()
                    },
                });
            }
        }
        misses
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn observed() -> Observed {
        Observed {
            sr5: 0.9,
            sr10: 0.95,
            filtered_sr5: Some(0.97),
            ate_mean_mm: 3.0,
            ate_rmse_mm: 4.0,
            reinit_count: 2,
            recovery_frames: vec![Some(4), None],
        }
    }

    #[test]
    fn bounds_pass_and_miss_on_the_right_side() {
        let pass = ExpectSpec {
            sr5_min: Some(0.9),
            filtered_sr5_min: Some(0.95),
            ate_mean_max_mm: Some(3.0),
            reinit_min: Some(1),
            reinit_max: Some(2),
            recovered_min: Some(0.5),
            ..ExpectSpec::default()
        };
        assert!(pass.check(&observed()).is_empty());
        let fail = ExpectSpec {
            sr5_min: Some(0.91),
            ate_rmse_max_mm: Some(3.9),
            reinit_max: Some(1),
            recovered_min: Some(0.6),
            recovery_frames_max: Some(10),
            ..ExpectSpec::default()
        };
        let misses = fail.check(&observed());
        let fields: Vec<&str> = misses.iter().map(|m| m.field.as_str()).collect();
        assert_eq!(
            fields,
            [
                "sr5_min",
                "recovered_min",
                "ate_rmse_max_mm",
                "reinit_max",
                "recovery_frames_max"
            ]
        );
        assert!(ExpectSpec::default().check(&observed()).is_empty());
    }

    #[test]
    fn ranges_are_checked() {
        let bad = ExpectSpec {
            sr5_min: Some(1.5),
            ..ExpectSpec::default()
        };
        assert!(
            matches!(bad.validate(), Err(Problem::OutOfRange { field, .. }) if field == "expect.sr5_min")
        );
        let bad = ExpectSpec {
            reinit_min: Some(3),
            reinit_max: Some(2),
            ..ExpectSpec::default()
        };
        assert!(bad.validate().is_err());
        let bad = ExpectSpec {
            ate_mean_max_mm: Some(f64::NAN),
            ..ExpectSpec::default()
        };
        assert!(bad.validate().is_err());
    }
}
