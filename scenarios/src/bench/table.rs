//! Pooled tables: the frames of every case together, per method, as the paper pools its ten
//! patients (Table 1: methods; Table 2: ablations), unfiltered and filtered.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::{BenchFile, Method};
use crate::expect::Miss;

/// Sums that pool per-frame position errors exactly across cases and shards.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pooled {
    /// Frames counted.
    pub frames: usize,
    /// Sum of the errors, mm.
    pub sum_mm: f64,
    /// Sum of the squared errors, mm².
    pub sum_sq_mm2: f64,
    /// Frames under 5 mm.
    pub under5: usize,
    /// Frames under 10 mm.
    pub under10: usize,
}

impl Pooled {
    /// The sums over the errors whose index passes `keep`.
    pub fn of(errors_mm: &[f64], keep: impl Fn(usize) -> bool) -> Pooled {
        let mut p = Pooled::default();
        for (i, &e) in errors_mm.iter().enumerate() {
            if keep(i) {
                p.frames += 1;
                p.sum_mm += e;
                p.sum_sq_mm2 += e * e;
                p.under5 += usize::from(e < 5.0);
                p.under10 += usize::from(e < 10.0);
            }
        }
        p
    }

    /// Adds another case's sums.
    pub fn add(&mut self, o: &Pooled) {
        self.frames += o.frames;
        self.sum_mm += o.sum_mm;
        self.sum_sq_mm2 += o.sum_sq_mm2;
        self.under5 += o.under5;
        self.under10 += o.under10;
    }

    fn share(&self, n: usize) -> f64 {
        if self.frames == 0 {
            0.0
        } else {
            n as f64 / self.frames as f64
        }
    }

    /// Mean error, mm (0 without frames).
    pub fn mean_mm(&self) -> f64 {
        if self.frames == 0 {
            0.0
        } else {
            self.sum_mm / self.frames as f64
        }
    }

    /// Population standard deviation, mm.
    pub fn std_mm(&self) -> f64 {
        if self.frames == 0 {
            return 0.0;
        }
        let m = self.mean_mm();
        (self.sum_sq_mm2 / self.frames as f64 - m * m)
            .max(0.0)
            .sqrt()
    }

    /// RMSE, mm.
    pub fn rmse_mm(&self) -> f64 {
        if self.frames == 0 {
            0.0
        } else {
            (self.sum_sq_mm2 / self.frames as f64).sqrt()
        }
    }

    /// Share of frames under 5 mm.
    pub fn sr5(&self) -> f64 {
        self.share(self.under5)
    }

    /// Share of frames under 10 mm.
    pub fn sr10(&self) -> f64 {
        self.share(self.under10)
    }
}

/// One method's pooled row.
#[derive(Clone, Debug, PartialEq)]
pub struct MethodTable {
    /// The method.
    pub method: Method,
    /// Cases it ran in.
    pub cases: usize,
    /// All frames.
    pub all: Pooled,
    /// Non-degraded frames.
    pub filtered: Pooled,
    /// Recovery time of every degradation event of every case, in case order.
    pub recovery_frames: Vec<Option<usize>>,
    /// Re-initialisations.
    pub reinit_count: usize,
    /// Failed frames.
    pub failed_frames: usize,
    /// Tracking time summed, ms.
    pub ms_total: f64,
}

impl MethodTable {
    /// Degradation events after which the error came back under 5 mm.
    pub fn recovered(&self) -> usize {
        self.recovery_frames.iter().flatten().count()
    }

    /// Share of the events recovered (`None` without events).
    pub fn recovered_share(&self) -> Option<f64> {
        let n = self.recovery_frames.len();
        (n > 0).then(|| self.recovered() as f64 / n as f64)
    }

    /// Median recovery time over the recovered events, frames.
    pub fn median_recovery_frames(&self) -> Option<f64> {
        let mut v: Vec<usize> = self.recovery_frames.iter().flatten().copied().collect();
        v.sort_unstable();
        match v.len() {
            0 => None,
            n if n % 2 == 1 => Some(v[n / 2] as f64),
            n => Some(0.5 * (v[n / 2 - 1] + v[n / 2]) as f64),
        }
    }

    /// Mean tracking time per frame, ms.
    pub fn ms_per_frame(&self) -> f64 {
        if self.all.frames == 0 {
            0.0
        } else {
            self.ms_total / self.all.frames as f64
        }
    }
}

/// Every method's pooled row, in table order.
#[derive(Clone, Debug, PartialEq)]
pub struct Tables {
    /// Rows.
    pub methods: Vec<MethodTable>,
}

/// Pools the cases of `file` per method.
pub fn pool(file: &BenchFile) -> Tables {
    Tables::of(file)
}

impl Tables {
    /// Pools the cases of `file` per method, in [`Method::ALL`] order.
    pub fn of(file: &BenchFile) -> Tables {
        let methods = Method::ALL
            .into_iter()
            .filter_map(|method| {
                let mut t = MethodTable {
                    method,
                    cases: 0,
                    all: Pooled::default(),
                    filtered: Pooled::default(),
                    recovery_frames: Vec::new(),
                    reinit_count: 0,
                    failed_frames: 0,
                    ms_total: 0.0,
                };
                for c in &file.cases {
                    for m in c.methods.iter().filter(|m| m.method == method) {
                        t.cases += 1;
                        t.all.add(&m.all);
                        t.filtered.add(&m.filtered);
                        t.recovery_frames.extend(m.recovery_frames.iter().copied());
                        t.reinit_count += m.reinit_count;
                        t.failed_frames += m.failed_frames;
                        t.ms_total += m.ms_total;
                    }
                }
                (t.cases > 0).then_some(t)
            })
            .collect();
        Tables { methods }
    }

    fn row(&self, m: Method) -> Option<&MethodTable> {
        self.methods.iter().find(|t| t.method == m)
    }

    /// The checks the paper's findings imply, each on the cases both methods ran (pooled SR-5
    /// over all frames): re-initialisation at least doubles SR-5, every ablation is below the
    /// full method, and PANSv2's median recovery is within 15 frames.
    pub fn paper_checks(&self, file: &BenchFile) -> Vec<(String, bool)> {
        let mut out = Vec::new();
        let Some(full) = self.row(Method::Pansv2) else {
            return out;
        };
        let common = |other: Method| -> Option<(f64, f64, usize)> {
            let (mut a, mut b, mut n) = (Pooled::default(), Pooled::default(), 0);
            for c in &file.cases {
                let find = |m: Method| c.methods.iter().find(|r| r.method == m);
                if let (Some(x), Some(y)) = (find(other), find(Method::Pansv2)) {
                    a.add(&x.all);
                    b.add(&y.all);
                    n += 1;
                }
            }
            (n > 0).then(|| (a.sr5(), b.sr5(), n))
        };
        if let Some((n, f, cases)) = common(Method::NoReinit) {
            out.push((
                format!("no-reinit SR-5 {n:.3} ≤ half of pansv2's {f:.3} ({cases} cases)"),
                n <= 0.5 * f,
            ));
        }
        for m in [Method::NoDepth, Method::NoLandmarks, Method::NoCenterline] {
            if let Some((a, f, cases)) = common(m) {
                out.push((
                    format!("{m} SR-5 {a:.3} < pansv2's {f:.3} ({cases} cases)"),
                    a < f,
                ));
            }
        }
        if let Some(r) = full.median_recovery_frames() {
            out.push((
                format!(
                    "pansv2 median recovery {r:.1} frames ≤ 15 ({} of {} events recovered)",
                    full.recovered(),
                    full.recovery_frames.len()
                ),
                r <= 15.0,
            ));
        }
        out
    }

    /// `table.md`.
    pub fn markdown(&self, file: &BenchFile) -> String {
        let mut s = String::new();
        let frames: usize = file.cases.iter().map(|c| c.frames).sum();
        let degraded: usize = file.cases.iter().map(|c| c.degraded_frames).sum();
        let _ = writeln!(s, "# Suite `{}`\n", file.suite.name);
        if !file.suite.description.is_empty() {
            let _ = writeln!(s, "{}\n", file.suite.description);
        }
        let _ = writeln!(
            s,
            "{} cases{}, {} frames, {} degraded ({:.1} %); bronchosim {}. Errors are per-frame \
             camera position errors without alignment, pooled over the frames of all cases; \
             SR-k = share of frames under k mm.\n",
            file.cases.len(),
            file.shard
                .as_deref()
                .map_or_else(String::new, |s| format!(" (shard {s})")),
            frames,
            degraded,
            100.0 * degraded as f64 / frames.max(1) as f64,
            file.bronchosim_version
        );
        let table = |s: &mut String, title: &str, rows: &[Method], filtered: bool| {
            let rows: Vec<&MethodTable> = rows.iter().filter_map(|m| self.row(*m)).collect();
            if rows.is_empty() {
                return;
            }
            let _ = writeln!(s, "## {title}\n");
            let _ = writeln!(s, "| method | frames | ATE mm | SR-5 | SR-10 |");
            let _ = writeln!(s, "|---|---:|---:|---:|---:|");
            for t in rows {
                let p = if filtered { &t.filtered } else { &t.all };
                let _ = writeln!(
                    s,
                    "| {} | {} | {:.2} ± {:.2} | {:.1} % | {:.1} % |",
                    t.method,
                    p.frames,
                    p.mean_mm(),
                    p.std_mm(),
                    100.0 * p.sr5(),
                    100.0 * p.sr10()
                );
            }
            let _ = writeln!(s);
        };
        let comparison = [Method::DepthReg, Method::NoReinit, Method::Pansv2];
        let ablation = [
            Method::Pansv2,
            Method::NoDepth,
            Method::NoLandmarks,
            Method::NoCenterline,
            Method::NoReinit,
        ];
        table(
            &mut s,
            "Table 1: methods, filtered frames (degraded frames left out)",
            &comparison,
            true,
        );
        table(
            &mut s,
            "Table 1 (unfiltered): methods, all frames",
            &comparison,
            false,
        );
        table(&mut s, "Table 2: ablation, all frames", &ablation, false);
        table(
            &mut s,
            "Table 2 (filtered): ablation, non-degraded frames",
            &ablation,
            true,
        );

        let _ = writeln!(s, "## Recovery and time\n");
        let _ = writeln!(
            s,
            "A degradation event is a run of degraded frames; it is recovered when the error is \
             back under 5 mm before the next event; recovery time counts frames from its end.\n"
        );
        let _ = writeln!(
            s,
            "| method | events | recovered | median recovery (frames) | re-inits | failed frames | \
             ms/frame (mean) |"
        );
        let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|");
        for t in &self.methods {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {:.1} |",
                t.method,
                t.recovery_frames.len(),
                t.recovered_share()
                    .map_or_else(|| "–".to_owned(), |r| format!("{:.1} %", 100.0 * r)),
                t.median_recovery_frames()
                    .map_or_else(|| "–".to_owned(), |r| format!("{r:.1}")),
                t.reinit_count,
                t.failed_frames,
                t.ms_per_frame()
            );
        }
        let _ = writeln!(
            s,
            "\nTimes are measured (the one figure that differs between runs): the tracker's \
             time per frame, cue generation and simulation excluded.\n"
        );

        let _ = writeln!(s, "## Per case (SR-5 / SR-10 over all frames)\n");
        let methods = file.suite.methods();
        let _ = write!(s, "| case | frames | degraded | AbsRel | F1 |");
        for m in &methods {
            let _ = write!(s, " {m} |");
        }
        let _ = write!(s, "\n|---|---:|---:|---:|---:|");
        for _ in &methods {
            let _ = write!(s, "---:|");
        }
        let _ = writeln!(s);
        for c in &file.cases {
            let _ = write!(
                s,
                "| {} | {} | {} | {} | {} |",
                c.id,
                c.frames,
                c.degraded_frames,
                c.depth_absrel
                    .map_or_else(|| "–".to_owned(), |v| format!("{v:.3}")),
                c.landmark_f1
                    .map_or_else(|| "–".to_owned(), |v| format!("{v:.3}"))
            );
            for m in &methods {
                match c.methods.iter().find(|r| r.method == *m) {
                    Some(r) => {
                        let _ = write!(
                            s,
                            " {:.0} / {:.0} % |",
                            100.0 * r.all.sr5(),
                            100.0 * r.all.sr10()
                        );
                    }
                    None => {
                        let _ = write!(s, " |");
                    }
                }
            }
            let _ = writeln!(s);
        }
        let checks = self.paper_checks(file);
        if !checks.is_empty() && file.shard.is_none() {
            let _ = writeln!(s, "\n## The paper's findings\n");
            for (what, ok) in checks {
                let _ = writeln!(s, "- {} {what}", if ok { "✔" } else { "✘" });
            }
        }
        s
    }

    /// `table.json`: the same figures for programs (fractions in [0, 1], mm, ms).
    pub fn json(&self, file: &BenchFile) -> serde_json::Value {
        let pooled = |p: &Pooled| {
            serde_json::json!({
                "frames": p.frames,
                "ate_mean_mm": p.mean_mm(),
                "ate_std_mm": p.std_mm(),
                "ate_rmse_mm": p.rmse_mm(),
                "sr5": p.sr5(),
                "sr10": p.sr10(),
            })
        };
        let methods: Vec<serde_json::Value> = self
            .methods
            .iter()
            .map(|t| {
                serde_json::json!({
                    "method": t.method,
                    "cases": t.cases,
                    "unfiltered": pooled(&t.all),
                    "filtered": pooled(&t.filtered),
                    "recovery": {
                        "events": t.recovery_frames.len(),
                        "recovered": t.recovered(),
                        "recovered_share": t.recovered_share(),
                        "median_frames": t.median_recovery_frames(),
                    },
                    "reinit_count": t.reinit_count,
                    "failed_frames": t.failed_frames,
                    "ms_per_frame_mean": t.ms_per_frame(),
                })
            })
            .collect();
        let cases: Vec<serde_json::Value> = file
            .cases
            .iter()
            .map(|c| {
                serde_json::json!({
                    "case": c.id,
                    "frames": c.frames,
                    "degraded_frames": c.degraded_frames,
                    "depth_absrel": c.depth_absrel,
                    "landmark_f1": c.landmark_f1,
                    "methods": c.methods.iter().map(|m| serde_json::json!({
                        "method": m.method,
                        "unfiltered": pooled(&m.all),
                        "filtered": pooled(&m.filtered),
                        "recovery_frames": m.recovery_frames,
                        "reinit_count": m.reinit_count,
                        "failed_frames": m.failed_frames,
                        "ms_per_frame_median": m.ms_median,
                        "missed": m.missed,
                    })).collect::<Vec<_>>(),
                })
            })
            .collect();
        serde_json::json!({
            "suite": file.suite.name,
            "bronchosim_version": file.bronchosim_version,
            "shard": file.shard,
            "methods": methods,
            "cases": cases,
            "paper_checks": self.paper_checks(file).into_iter()
                .map(|(what, ok)| serde_json::json!({"check": what, "passed": ok}))
                .collect::<Vec<_>>(),
        })
    }
}

/// A miss's line for messages: `where: expect.field bound but got value`.
pub fn miss_line(place: &str, m: &Miss) -> String {
    format!(
        "{place}: expect.{} {} but got {}",
        m.field, m.bound, m.observed
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooled_sums_match_direct_figures() {
        let e = [1.0, 4.0, 6.0, 12.0];
        let p = Pooled::of(&e, |_| true);
        assert_eq!((p.frames, p.under5, p.under10), (4, 2, 3));
        assert!((p.mean_mm() - 5.75).abs() < 1e-12);
        let var = e.iter().map(|x| (x - 5.75) * (x - 5.75)).sum::<f64>() / 4.0;
        assert!((p.std_mm() - var.sqrt()).abs() < 1e-12);
        let mut a = Pooled::of(&e[..2], |_| true);
        a.add(&Pooled::of(&e[2..], |_| true));
        assert_eq!(a, p);
        let f = Pooled::of(&e, |i| i != 3);
        assert_eq!((f.frames, f.sr10()), (3, 1.0));
        assert_eq!(Pooled::default().sr5(), 0.0);
    }

    #[test]
    fn median_recovery_ignores_events_never_recovered() {
        let t = MethodTable {
            method: Method::Pansv2,
            cases: 1,
            all: Pooled::default(),
            filtered: Pooled::default(),
            recovery_frames: vec![Some(4), None, Some(10), Some(2)],
            reinit_count: 0,
            failed_frames: 0,
            ms_total: 0.0,
        };
        assert_eq!(t.median_recovery_frames(), Some(4.0));
        assert_eq!(t.recovered(), 3);
        assert_eq!(t.recovered_share(), Some(0.75));
    }
}
