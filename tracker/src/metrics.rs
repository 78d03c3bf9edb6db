//! Trajectory metrics: per-frame errors, ATE, SR-5/SR-10, filtered metrics, re-initialisation
//! events and recovery times (the paper's evaluation; REFERENCE.md "Metrics").
//!
//! - **Position error**: Euclidean distance between estimated and true camera centres in the CT
//!   (world) frame, mm, with *no* trajectory alignment: the tracker works in CT coordinates, so
//!   an offset is an error. This is evo's APE of the translation part with no alignment
//!   (`evo_ape tum gt.tum est.tum`); the test `agrees_with_evo_ape` holds the numbers evo printed.
//! - **Orientation error**: the angle of the relative rotation `gt⁻¹ · est`, degrees (evo's
//!   `-r angle_deg`).
//! - **Association**: an estimate belongs to a true frame when their stamps differ by at most
//!   [`TIME_MATCH_TOLERANCE_S`] (1 µs, the resolution of our TUM files); the nearest one wins,
//!   the first on ties. This is evo's nearest-stamp association with a `--t_max_diff` of 1 µs
//!   instead of its default 10 ms: the simulator writes truth and estimate on the same frame
//!   clock, so exact matching loses nothing, and it never pairs an estimate with a neighbouring
//!   frame. Files with identical stamps give the same pairs under evo's default. True frames
//!   without an estimate are left out of the metrics, as evo does.
//! - **ATE** statistics over the frames: mean, population standard deviation (numpy's and evo's
//!   `std`), RMSE, median (mean of the middle two for an even count), min, max.
//! - **SR-k**: the fraction (in [0, 1]) of frames with error strictly below k mm, k = 5, 10.
//! - **Filtered** metrics are the same statistics over the frames a mask keeps (non-degraded
//!   frames: the paper's test set removes uninformative frames).
//! - **Recovery time** of a degradation span (a maximal run of degraded frames): the number of
//!   frames from the first non-degraded frame after it to the first frame with error below
//!   [`RECOVERED_MM`] (0 when the tracker is already within 5 mm as the view clears). `None`
//!   when no frame before the next degradation (or the end) is within 5 mm: the tracker had not
//!   recovered when it was put to the test again.
//!
//! Frame indices here count the frames of the error list (true frames that have an estimate).

use bronchosim::pose::{Pose, StampedPose};
use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};

/// Largest stamp difference, seconds, at which an estimate and a true pose are the same frame.
pub const TIME_MATCH_TOLERANCE_S: f64 = 1e-6;
/// SR-5 threshold, mm.
pub const SR5_MM: f64 = 5.0;
/// SR-10 threshold, mm.
pub const SR10_MM: f64 = 10.0;
/// A frame counts as recovered when its position error is below this, mm.
pub const RECOVERED_MM: f64 = 5.0;

/// The error of one estimated frame against the truth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameError {
    /// Index of the true pose in its trajectory.
    pub gt_index: usize,
    /// Index of the matched estimate in its trajectory.
    pub est_index: usize,
    /// Stamp of the true pose, seconds.
    pub t_s: f64,
    /// Distance between the camera centres, mm.
    pub error_mm: f64,
    /// Angle of the relative rotation, degrees in [0, 180].
    pub angle_deg: f64,
}

/// Position error (mm) and orientation error (degrees) of `est` against `gt`, both
/// `world_from_camera`, computed in `f64`.
pub fn pose_error(gt: &Pose, est: &Pose) -> (f64, f64) {
    let error_mm = (est.translation_mm.as_dvec3() - gt.translation_mm.as_dvec3()).length();
    let relative: DQuat = gt.rotation.as_dquat().conjugate() * est.rotation.as_dquat();
    let v = DVec3::new(relative.x, relative.y, relative.z).length();
    // 2·atan2(|v|, |w|) is accurate at small angles, where 2·acos(|w|) loses half its digits;
    // it also does not need |q| = 1.
    let angle_deg = (2.0 * v.atan2(relative.w.abs())).to_degrees();
    (error_mm, angle_deg)
}

/// Pairs `(gt_index, est_index)` of frames whose stamps agree within
/// [`TIME_MATCH_TOLERANCE_S`], in the order of `gt` (see the module docs).
pub fn associate(gt: &[StampedPose], est: &[StampedPose]) -> Vec<(usize, usize)> {
    // Estimates sorted by stamp (stable, so equal stamps keep file order) for binary search.
    let mut order: Vec<usize> = (0..est.len()).collect();
    order.sort_by(|&a, &b| est[a].t_s.total_cmp(&est[b].t_s));
    let mut pairs = Vec::with_capacity(gt.len().min(est.len()));
    for (gi, g) in gt.iter().enumerate() {
        let pos = order.partition_point(|&e| est[e].t_s < g.t_s);
        let mut best: Option<(f64, usize)> = None;
        // The nearest stamp is at `pos` or just before it; among equal stamps take the first
        // in file order, as evo's `argmin` does.
        let candidates = [pos.checked_sub(1), Some(pos)];
        for slot in candidates.into_iter().flatten() {
            let Some(&ei) = order.get(slot) else { continue };
            let t_candidate = est[ei].t_s;
            let first_with_stamp = order[..=slot]
                .iter()
                .rev()
                .take_while(|&&e| est[e].t_s == t_candidate)
                .min()
                .copied()
                .unwrap_or(ei);
            let diff = (t_candidate - g.t_s).abs();
            let better = match best {
                None => true,
                Some((d, i)) => diff < d || (diff == d && first_with_stamp < i),
            };
            if better {
                best = Some((diff, first_with_stamp));
            }
        }
        if let Some((diff, ei)) = best
            && diff <= TIME_MATCH_TOLERANCE_S
        {
            pairs.push((gi, ei));
        }
    }
    pairs
}

/// Per-frame errors of `est` against `gt` for every true frame that has an estimate, in the
/// order of `gt`. Empty when no stamps match.
pub fn frame_errors(gt: &[StampedPose], est: &[StampedPose]) -> Vec<FrameError> {
    associate(gt, est)
        .into_iter()
        .map(|(gi, ei)| {
            let (error_mm, angle_deg) = pose_error(&gt[gi].pose, &est[ei].pose);
            FrameError {
                gt_index: gi,
                est_index: ei,
                t_s: gt[gi].t_s,
                error_mm,
                angle_deg,
            }
        })
        .collect()
}

/// ATE statistics and success rates over a set of frames.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryMetrics {
    /// Frames counted.
    pub frames: usize,
    /// Mean position error, mm.
    pub ate_mean_mm: f64,
    /// Population standard deviation of the position error, mm (as numpy and evo).
    pub ate_std_mm: f64,
    /// Root mean square position error, mm.
    pub ate_rmse_mm: f64,
    /// Median position error, mm.
    pub ate_median_mm: f64,
    /// Smallest position error, mm.
    pub ate_min_mm: f64,
    /// Largest position error, mm.
    pub ate_max_mm: f64,
    /// Fraction of frames with error below 5 mm, in [0, 1].
    pub sr5: f64,
    /// Fraction of frames with error below 10 mm, in [0, 1].
    pub sr10: f64,
    /// Mean orientation error, degrees.
    pub angle_mean_deg: f64,
}

impl TrajectoryMetrics {
    /// Statistics over all `errors`; `None` when there are none.
    pub fn from_errors(errors: &[FrameError]) -> Option<Self> {
        Self::from_iter(errors.iter())
    }

    /// Statistics over the frames whose `keep` flag is set (e.g. the non-degraded frames);
    /// `keep` has one flag per error. `Ok(None)` when no frame is kept.
    pub fn from_errors_where(
        errors: &[FrameError],
        keep: &[bool],
    ) -> Result<Option<Self>, MetricsError> {
        check_len("keep mask", errors.len(), keep.len())?;
        Ok(Self::from_iter(
            errors.iter().zip(keep).filter(|(_, k)| **k).map(|(e, _)| e),
        ))
    }

    fn from_iter<'a>(errors: impl Iterator<Item = &'a FrameError>) -> Option<Self> {
        let mut mm: Vec<f64> = Vec::new();
        let mut angle_sum_deg = 0.0;
        for e in errors {
            mm.push(e.error_mm);
            angle_sum_deg += e.angle_deg;
        }
        if mm.is_empty() {
            return None;
        }
        let frames = mm.len();
        let n = frames as f64;
        let mean = mm.iter().sum::<f64>() / n;
        // Two passes, as numpy's `std`: the mean first, then the spread about it.
        let variance = mm.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / n;
        let rmse = (mm.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        let below = |k: f64| mm.iter().filter(|&&e| e < k).count() as f64 / n;
        let (sr5, sr10) = (below(SR5_MM), below(SR10_MM));
        mm.sort_by(f64::total_cmp);
        let median = if frames % 2 == 1 {
            mm[frames / 2]
        } else {
            0.5 * (mm[frames / 2 - 1] + mm[frames / 2])
        };
        Some(Self {
            frames,
            ate_mean_mm: mean,
            ate_std_mm: variance.sqrt(),
            ate_rmse_mm: rmse,
            ate_median_mm: median,
            ate_min_mm: mm[0],
            ate_max_mm: mm[frames - 1],
            sr5,
            sr10,
            angle_mean_deg: angle_sum_deg / n,
        })
    }
}

/// A degradation span and how long the tracker took to recover from it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Recovery {
    /// First degraded frame of the span.
    pub start: usize,
    /// One past its last degraded frame: the first frame with a clear view (may equal the
    /// frame count when the span runs to the end).
    pub end: usize,
    /// Frames from `end` to the first frame within [`RECOVERED_MM`]; `None` when none before
    /// the next degradation or the end of the run.
    pub frames: Option<usize>,
}

/// Degradation spans of `degraded` (one flag per error) and their recovery times.
pub fn recoveries(errors: &[FrameError], degraded: &[bool]) -> Result<Vec<Recovery>, MetricsError> {
    check_len("degraded flags", errors.len(), degraded.len())?;
    let mut spans = Vec::new();
    let mut i = 0;
    while i < degraded.len() {
        if !degraded[i] {
            i += 1;
            continue;
        }
        let start = i;
        while i < degraded.len() && degraded[i] {
            i += 1;
        }
        spans.push((start, i));
    }
    let mut out = Vec::with_capacity(spans.len());
    for (k, &(start, end)) in spans.iter().enumerate() {
        let window_end = spans.get(k + 1).map_or(errors.len(), |next| next.0);
        let frames = errors[end..window_end]
            .iter()
            .position(|e| e.error_mm < RECOVERED_MM);
        out.push(Recovery { start, end, frames });
    }
    Ok(out)
}

/// Indices of the frames whose re-initialisation flag is set.
pub fn reinit_events(reinit: &[bool]) -> Vec<usize> {
    reinit
        .iter()
        .enumerate()
        .filter_map(|(i, &r)| r.then_some(i))
        .collect()
}

/// What the closed loop knows about a frame besides its error.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameFlags {
    /// The view was degraded (artifacts); such frames are left out of the filtered metrics.
    pub degraded: bool,
    /// The tracker re-initialised at this frame.
    pub reinit: bool,
}

/// Everything the evaluation reports for one run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    /// Over all frames ("unfiltered"); `None` when there are none. Serialised flat, so its
    /// keys (`frames`, `ate_mean_mm`, …) sit at the top level.
    #[serde(flatten)]
    pub unfiltered: Option<TrajectoryMetrics>,
    /// Over the non-degraded frames ("filtered"); `None` when every frame is degraded.
    pub filtered: Option<TrajectoryMetrics>,
    /// Number of re-initialisations.
    pub reinit_count: usize,
    /// Frames at which the tracker re-initialised.
    pub reinit_frames: Vec<usize>,
    /// Recovery time of each degradation span, in order (`recoveries[i].frames`).
    pub recovery_frames: Vec<Option<usize>>,
    /// The degradation spans with their recovery times.
    pub recoveries: Vec<Recovery>,
}

impl RunMetrics {
    /// Metrics of a run from its per-frame errors and flags (one flag set per error).
    pub fn compute(errors: &[FrameError], flags: &[FrameFlags]) -> Result<Self, MetricsError> {
        check_len("frame flags", errors.len(), flags.len())?;
        let degraded: Vec<bool> = flags.iter().map(|f| f.degraded).collect();
        let clear: Vec<bool> = degraded.iter().map(|d| !d).collect();
        let reinit: Vec<bool> = flags.iter().map(|f| f.reinit).collect();
        let recoveries = recoveries(errors, &degraded)?;
        let reinit_frames = reinit_events(&reinit);
        Ok(Self {
            unfiltered: TrajectoryMetrics::from_errors(errors),
            filtered: TrajectoryMetrics::from_errors_where(errors, &clear)?,
            reinit_count: reinit_frames.len(),
            reinit_frames,
            recovery_frames: recoveries.iter().map(|r| r.frames).collect(),
            recoveries,
        })
    }
}

/// Inputs to the metrics that do not fit together.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum MetricsError {
    /// Per-frame flags do not have one entry per frame error.
    #[error(
        "metrics: {what} has {got} entries but there are {expected} frame errors; give one per frame"
    )]
    LengthMismatch {
        /// Which input.
        what: &'static str,
        /// Number of frame errors.
        expected: usize,
        /// Entries given.
        got: usize,
    },
}

fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), MetricsError> {
    if expected == got {
        Ok(())
    } else {
        Err(MetricsError::LengthMismatch {
            what,
            expected,
            got,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bronchosim::pose::parse_tum;
    use glam::{Quat, Vec3};

    const EVO_GT: &str = include_str!("../tests/data/evo_gt.tum");
    const EVO_EST: &str = include_str!("../tests/data/evo_est.tum");

    /// What evo 1.38.1 printed for the files above (12 true frames; the estimate lacks frame 3
    /// and has an extra pose at t = 5 s, so 11 frames are compared). Regenerate with
    /// `pip install evo` and, in `tracker/tests/data/`:
    /// `evo_ape tum evo_gt.tum evo_est.tum` (translation, no alignment) and
    /// `evo_ape tum evo_gt.tum evo_est.tum -r angle_deg`.
    struct EvoStats {
        max: f64,
        mean: f64,
        median: f64,
        min: f64,
        rmse: f64,
        sse: f64,
        std: f64,
    }
    const EVO_TRANSLATION_MM: EvoStats = EvoStats {
        max: 18.027756,
        mean: 6.378443,
        median: 5.008992,
        min: 0.374166,
        rmse: 8.239208,
        sse: 746.730000,
        std: 5.215363,
    };
    const EVO_ANGLE_DEG: EvoStats = EvoStats {
        max: 90.352705,
        mean: 17.039179,
        median: 5.302545,
        min: 0.000000,
        rmse: 31.616393,
        sse: 10995.559381,
        std: 26.631986,
    };

    /// evo prints six decimals; our poses pass through f32, which moves errors by ~1e-6.
    fn near(got: f64, want: f64, what: &str) {
        assert!(
            (got - want).abs() <= 2e-6 * want.abs().max(1.0),
            "{what}: {got} but evo printed {want}"
        );
    }

    fn stats(values: &[f64]) -> EvoStats {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let sse = values.iter().map(|v| v * v).sum::<f64>();
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let mid = sorted.len() / 2;
        EvoStats {
            max: sorted[sorted.len() - 1],
            mean,
            median: if sorted.len() % 2 == 1 {
                sorted[mid]
            } else {
                0.5 * (sorted[mid - 1] + sorted[mid])
            },
            min: sorted[0],
            rmse: (sse / n).sqrt(),
            sse,
            std: (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n).sqrt(),
        }
    }

    #[test]
    fn agrees_with_evo_ape() {
        let gt = parse_tum(EVO_GT, "evo_gt.tum").expect("fixture parses");
        let est = parse_tum(EVO_EST, "evo_est.tum").expect("fixture parses");
        let errors = frame_errors(&gt, &est);
        assert_eq!(errors.len(), 11);
        assert!(errors.iter().all(|e| e.gt_index != 3));
        let m = TrajectoryMetrics::from_errors(&errors).expect("frames");
        let evo = &EVO_TRANSLATION_MM;
        assert_eq!(m.frames, 11);
        near(m.ate_max_mm, evo.max, "max");
        near(m.ate_mean_mm, evo.mean, "mean");
        near(m.ate_median_mm, evo.median, "median");
        near(m.ate_min_mm, evo.min, "min");
        near(m.ate_rmse_mm, evo.rmse, "rmse");
        near(
            m.ate_rmse_mm * m.ate_rmse_mm * m.frames as f64,
            evo.sse,
            "sse",
        );
        near(m.ate_std_mm, evo.std, "std");
        // Counted by hand from the fixture's offsets: 0.37, 0.5, 1.87, 3.46, 4.33 mm are below
        // 5; 5.01, 6.32, 7.81, 9.11 below 10; 13.34 and 18.03 above.
        assert_eq!(m.sr5, 5.0 / 11.0);
        assert_eq!(m.sr10, 9.0 / 11.0);

        let angles: Vec<f64> = errors.iter().map(|e| e.angle_deg).collect();
        let a = stats(&angles);
        let evo = &EVO_ANGLE_DEG;
        near(a.max, evo.max, "angle max");
        near(a.mean, evo.mean, "angle mean");
        near(m.angle_mean_deg, evo.mean, "angle_mean_deg");
        near(a.median, evo.median, "angle median");
        near(a.min, evo.min, "angle min");
        near(a.rmse, evo.rmse, "angle rmse");
        near(a.sse, evo.sse, "angle sse");
        near(a.std, evo.std, "angle std");
    }

    fn stamped(t_s: f64, x_mm: f32) -> StampedPose {
        StampedPose {
            t_s,
            pose: Pose::new(Quat::IDENTITY, Vec3::new(x_mm, 0.0, 0.0)),
        }
    }

    fn errors_of(mm: &[f64]) -> Vec<FrameError> {
        mm.iter()
            .enumerate()
            .map(|(i, &e)| FrameError {
                gt_index: i,
                est_index: i,
                t_s: i as f64 / 15.0,
                error_mm: e,
                angle_deg: 2.0 * e,
            })
            .collect()
    }

    #[test]
    fn association_is_exact_to_a_microsecond() {
        let gt = [stamped(0.0, 0.0), stamped(0.1, 0.0), stamped(0.2, 0.0)];
        let est = [
            stamped(0.2000005, 1.0), // within 1 µs of frame 2
            stamped(0.1002, 2.0),    // 0.2 ms off: evo's default would match it, we do not
            stamped(0.0, 3.0),
            stamped(0.0, 4.0), // a duplicate stamp: the first in the file wins
        ];
        assert_eq!(associate(&gt, &est), vec![(0, 2), (2, 0)]);
        let errors = frame_errors(&gt, &est);
        assert_eq!(errors[0].error_mm, 3.0);
        assert_eq!(errors[1].error_mm, 1.0);
        assert!(associate(&gt, &[]).is_empty());
        assert!(frame_errors(&[], &est).is_empty());
    }

    #[test]
    fn pose_error_measures_position_and_angle() {
        let gt = Pose::new(Quat::from_rotation_y(0.4), Vec3::new(1.0, 2.0, 3.0));
        let est = Pose::new(
            Quat::from_rotation_y(0.4) * Quat::from_rotation_x(10f32.to_radians()),
            Vec3::new(4.0, 6.0, 3.0),
        );
        let (mm, deg) = pose_error(&gt, &est);
        assert!((mm - 5.0).abs() < 1e-9);
        assert!((deg - 10.0).abs() < 1e-4, "{deg}");
        // q and −q are the same orientation.
        let flipped = Pose {
            rotation: -gt.rotation,
            translation_mm: gt.translation_mm,
        };
        assert!(pose_error(&gt, &flipped).1 < 1e-9);
        let (_, half_turn) = pose_error(
            &Pose::IDENTITY,
            &Pose::new(Quat::from_rotation_z(std::f32::consts::PI), Vec3::ZERO),
        );
        assert!((half_turn - 180.0).abs() < 1e-4);
    }

    #[test]
    fn statistics_follow_numpy_conventions() {
        let m = TrajectoryMetrics::from_errors(&errors_of(&[1.0, 2.0, 4.0, 5.0, 12.0, 10.0]))
            .expect("frames");
        assert_eq!(m.frames, 6);
        assert_eq!(m.ate_mean_mm, 34.0 / 6.0);
        assert_eq!(m.ate_median_mm, 4.5, "mean of the middle two");
        assert_eq!((m.ate_min_mm, m.ate_max_mm), (1.0, 12.0));
        // 5 and 10 are not below 5 and 10: success is strict.
        assert_eq!(m.sr5, 3.0 / 6.0);
        assert_eq!(m.sr10, 4.0 / 6.0);
        let mean = 34.0 / 6.0;
        let var: f64 = [1.0, 2.0, 4.0, 5.0, 12.0, 10.0]
            .iter()
            .map(|v: &f64| (v - mean) * (v - mean))
            .sum::<f64>()
            / 6.0;
        assert!((m.ate_std_mm - var.sqrt()).abs() < 1e-12, "population sd");
        assert!((m.ate_rmse_mm - (290.0f64 / 6.0).sqrt()).abs() < 1e-12);
        assert!((m.angle_mean_deg - 2.0 * mean).abs() < 1e-12);
        assert!(TrajectoryMetrics::from_errors(&[]).is_none());
    }

    #[test]
    fn filtered_metrics_use_only_kept_frames() {
        let errors = errors_of(&[1.0, 30.0, 40.0, 3.0]);
        let keep = [true, false, false, true];
        let m = TrajectoryMetrics::from_errors_where(&errors, &keep)
            .expect("lengths match")
            .expect("frames kept");
        assert_eq!(m.frames, 2);
        assert_eq!(m.ate_mean_mm, 2.0);
        assert_eq!(m.sr5, 1.0);
        assert_eq!(
            TrajectoryMetrics::from_errors_where(&errors, &[false; 4]),
            Ok(None)
        );
        assert_eq!(
            TrajectoryMetrics::from_errors_where(&errors, &[true; 3]),
            Err(MetricsError::LengthMismatch {
                what: "keep mask",
                expected: 4,
                got: 3
            })
        );
    }

    #[test]
    fn recovery_counts_frames_after_each_degradation() {
        //                  0    1    2     3     4     5    6    7     8     9    10    11
        let mm = [
            1.0, 1.0, 20.0, 20.0, 12.0, 8.0, 4.0, 2.0, 30.0, 30.0, 9.0, 7.0,
        ];
        let degraded = [
            false, true, true, false, false, false, false, false, true, false, false, false,
        ];
        let errors = errors_of(&mm);
        let r = recoveries(&errors, &degraded).expect("lengths match");
        assert_eq!(
            r,
            vec![
                // The view clears at frame 3; frame 6 is the first under 5 mm: 3 frames.
                Recovery {
                    start: 1,
                    end: 3,
                    frames: Some(3)
                },
                // Clears at 9 and never gets back under 5 mm.
                Recovery {
                    start: 8,
                    end: 9,
                    frames: None
                },
            ]
        );
        // Already within 5 mm when the view clears: 0 frames.
        let quick = recoveries(&errors_of(&[1.0, 9.0, 2.0]), &[false, true, false]).expect("ok");
        assert_eq!(quick[0].frames, Some(0));
        // A recovery after the next degradation does not count for the earlier one.
        let late = recoveries(
            &errors_of(&[9.0, 9.0, 9.0, 9.0, 1.0]),
            &[true, false, true, false, false],
        )
        .expect("ok");
        assert_eq!(late[0].frames, None);
        assert_eq!(late[1].frames, Some(1));
        // A span running to the end has no frame to recover in.
        let end = recoveries(&errors_of(&[1.0, 9.0]), &[false, true]).expect("ok");
        assert_eq!(
            end,
            vec![Recovery {
                start: 1,
                end: 2,
                frames: None
            }]
        );
        assert!(recoveries(&errors, &degraded[..3]).is_err());
    }

    #[test]
    fn run_metrics_gather_everything_and_serialise_flat() {
        let errors = errors_of(&[1.0, 20.0, 6.0, 2.0]);
        let flags = [
            FrameFlags::default(),
            FrameFlags {
                degraded: true,
                reinit: false,
            },
            FrameFlags {
                degraded: false,
                reinit: true,
            },
            FrameFlags::default(),
        ];
        let run = RunMetrics::compute(&errors, &flags).expect("lengths match");
        assert_eq!(run.unfiltered.map(|m| m.frames), Some(4));
        assert_eq!(run.filtered.map(|m| m.frames), Some(3));
        assert_eq!(run.reinit_count, 1);
        assert_eq!(run.reinit_frames, vec![2]);
        assert_eq!(run.recovery_frames, vec![Some(1)]);
        let json = serde_json::to_value(&run).expect("serialises");
        assert_eq!(json["frames"], 4);
        assert_eq!(json["filtered"]["frames"], 3);
        assert_eq!(json["sr5"], 0.5);
        assert_eq!(json["recovery_frames"][0], 1);
        let back: RunMetrics = serde_json::from_value(json).expect("reads back");
        assert_eq!(back, run);
        assert!(RunMetrics::compute(&errors, &flags[..2]).is_err());
        let empty = RunMetrics::compute(&[], &[]).expect("empty is fine");
        assert!(empty.unfiltered.is_none() && empty.filtered.is_none());
    }
}
