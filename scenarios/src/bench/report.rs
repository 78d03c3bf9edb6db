//! The bench's pictures and pages: per-case plots, the suite's bar chart, `report.html` (opens
//! from disk, no server: images are linked relative to it) and `junit.xml`.

use std::fmt::Write as _;
use std::path::Path;

use super::table::{MethodTable, Pooled, Tables, miss_line};
use super::{BenchFile, Method};
use crate::expect::Miss;
use crate::junit::{JunitCase, JunitFailure, JunitReport};
use crate::plots::{self, ErrorSeries, SuccessBars, TrajectoryPlot};
use crate::run::{FlownCase, RunReport};

/// Cap of the error axis, mm: beyond it a lost tracker's error says nothing more.
const ERROR_AXIS_MAX_MM: f64 = 50.0;

/// Writes the plots of one case into `case_dir`: `errors.png` (error over time, every
/// method), `trajectory_<method>.png` for PANSv2 (or the first method), `success.png`.
pub(super) fn case_plots(
    case_dir: &Path,
    flown: &FlownCase,
    reports: &[RunReport],
) -> Result<(), String> {
    write_case_plots(case_dir, flown, reports, &flown.scenario).map_err(|e| e.to_string())
}

/// The plots of a flown case (shared by `bench` and `run`).
pub fn write_case_plots(
    dir: &Path,
    flown: &FlownCase,
    reports: &[RunReport],
    title: &str,
) -> Result<(), plots::PlotError> {
    let gt: Vec<[f64; 3]> = flown
        .truth
        .iter()
        .map(|t| t.pose.pose.translation_mm.as_dvec3().to_array())
        .collect();
    let lines: Vec<(String, Vec<f64>)> = flown
        .tracks
        .iter()
        .map(|(spec, track)| {
            let e = track
                .iter()
                .zip(&gt)
                .map(|(t, g)| {
                    let p = t.pose.pose.translation_mm.as_dvec3().to_array();
                    ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2) + (p[2] - g[2]).powi(2)).sqrt()
                })
                .collect();
            (spec.name.clone(), e)
        })
        .collect();
    plots::error_over_time(
        &dir.join("errors.png"),
        &ErrorSeries {
            title: format!("{title}: position error over time (grey: degraded frames)"),
            t_s: flown.truth.iter().map(|t| t.pose.t_s).collect(),
            degraded: flown.truth.iter().map(|t| t.degraded).collect(),
            branch: flown.truth.iter().map(|t| t.branch.clone()).collect(),
            lines,
            bound_mm: Some(ERROR_AXIS_MAX_MM),
        },
    )?;
    let shown = flown
        .tracks
        .iter()
        .position(|(s, _)| s.name == Method::Pansv2.name())
        .unwrap_or(0);
    let (spec, track) = &flown.tracks[shown];
    plots::trajectories(
        &dir.join(format!("trajectory_{}.png", spec.name)),
        &TrajectoryPlot {
            title: format!(
                "{title}: true and estimated ({}) camera positions",
                spec.name
            ),
            centerlines_mm: flown.centerlines_mm.clone(),
            truth_mm: gt.clone(),
            estimate_mm: track
                .iter()
                .map(|t| t.pose.pose.translation_mm.as_dvec3().to_array())
                .collect(),
            estimate_label: spec.name.clone(),
        },
    )?;
    plots::success_bars(
        &dir.join("success.png"),
        &SuccessBars {
            title: format!("{title}: success rates per method"),
            methods: reports
                .iter()
                .map(|r| (r.method.name.clone(), r.sr5, r.sr10))
                .collect(),
        },
    )?;
    Ok(())
}

/// `success.png` of the whole suite and `report.html`.
pub(super) fn plots_and_html(
    out_dir: &Path,
    file: &BenchFile,
    tables: &Tables,
) -> Result<(), String> {
    plots::success_bars(
        &out_dir.join("success.png"),
        &SuccessBars {
            title: format!(
                "suite {}: pooled success rates (all frames)",
                file.suite.name
            ),
            methods: tables
                .methods
                .iter()
                .map(|t| (t.method.name().to_owned(), t.all.sr5(), t.all.sr10()))
                .collect(),
        },
    )
    .map_err(|e| e.to_string())?;
    bronchosim::dataset::write_atomic(&out_dir.join("report.html"), html(file, tables).as_bytes())
        .map_err(|e| e.to_string())
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn pct(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

fn pooled_cells(p: &Pooled) -> String {
    format!(
        "<td>{}</td><td>{:.2} ± {:.2}</td><td>{}</td><td>{}</td>",
        p.frames,
        p.mean_mm(),
        p.std_mm(),
        pct(p.sr5()),
        pct(p.sr10())
    )
}

fn html(file: &BenchFile, tables: &Tables) -> String {
    let mut s = String::new();
    let title = format!("bronchosim bench: suite {}", file.suite.name);
    let _ = write!(
        s,
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t}</title>\
         <style>body{{font-family:system-ui,sans-serif;max-width:1280px;margin:2em auto;\
         padding:0 1em;color:#222}}table{{border-collapse:collapse;margin:1em 0}}\
         td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}\
         th:first-child,td:first-child{{text-align:left}}th{{background:#f3f3f3}}\
         img{{max-width:100%;border:1px solid #ddd;margin:4px 0}}.ok{{color:#1a7f37}}\
         .bad{{color:#c62828}}h2{{border-bottom:1px solid #ddd}}</style></head><body>\n\
         <h1>{t}</h1>\n<p>{d}</p>\n",
        t = esc(&title),
        d = esc(&file.suite.description)
    );
    let frames: usize = file.cases.iter().map(|c| c.frames).sum();
    let degraded: usize = file.cases.iter().map(|c| c.degraded_frames).sum();
    let _ = writeln!(
        s,
        "<p>{} cases, {} frames ({} degraded, {}), bronchosim {}. Per-frame camera position \
         error without alignment, pooled over all cases; SR-k = share of frames under k mm.</p>",
        file.cases.len(),
        frames,
        degraded,
        pct(degraded as f64 / frames.max(1) as f64),
        esc(&file.bronchosim_version)
    );
    let table = |s: &mut String, caption: &str, rows: &[&MethodTable], filtered: bool| {
        if rows.is_empty() {
            return;
        }
        let _ = writeln!(
            s,
            "<h2>{}</h2><table><tr><th>method</th><th>frames</th><th>ATE mm</th><th>SR-5</th>\
             <th>SR-10</th></tr>",
            esc(caption)
        );
        for t in rows {
            let p = if filtered { &t.filtered } else { &t.all };
            let _ = writeln!(
                s,
                "<tr><td title=\"{}\">{}</td>{}</tr>",
                esc(t.method.description()),
                t.method,
                pooled_cells(p)
            );
        }
        s.push_str("</table>\n");
    };
    let pick = |ms: &[Method]| -> Vec<&MethodTable> {
        ms.iter()
            .filter_map(|m| tables.methods.iter().find(|t| t.method == *m))
            .collect()
    };
    let comparison = pick(&[Method::DepthReg, Method::NoReinit, Method::Pansv2]);
    let ablation = pick(&[
        Method::Pansv2,
        Method::NoDepth,
        Method::NoLandmarks,
        Method::NoCenterline,
        Method::NoReinit,
    ]);
    table(
        &mut s,
        "Table 1: methods, filtered frames",
        &comparison,
        true,
    );
    table(&mut s, "Table 1: methods, all frames", &comparison, false);
    table(&mut s, "Table 2: ablation, all frames", &ablation, false);
    table(
        &mut s,
        "Table 2: ablation, filtered frames",
        &ablation,
        true,
    );
    s.push_str("<img src=\"success.png\" alt=\"pooled success rates\">\n");
    let _ = writeln!(
        s,
        "<h2>Recovery and time</h2><table><tr><th>method</th><th>degradation events</th>\
         <th>recovered</th><th>median recovery (frames)</th><th>re-inits</th>\
         <th>failed frames</th><th>ms/frame</th></tr>"
    );
    for t in &tables.methods {
        let _ = writeln!(
            s,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.1}</td></tr>",
            t.method,
            t.recovery_frames.len(),
            t.recovered_share().map_or_else(|| "–".to_owned(), pct),
            t.median_recovery_frames()
                .map_or_else(|| "–".to_owned(), |r| format!("{r:.1}")),
            t.reinit_count,
            t.failed_frames,
            t.ms_per_frame()
        );
    }
    s.push_str("</table>\n");
    let checks = tables.paper_checks(file);
    if !checks.is_empty() && file.shard.is_none() {
        s.push_str("<h2>The paper's findings</h2><ul>\n");
        for (what, ok) in checks {
            let _ = writeln!(
                s,
                "<li class=\"{}\">{} {}</li>",
                if ok { "ok" } else { "bad" },
                if ok { "✔" } else { "✘" },
                esc(&what)
            );
        }
        s.push_str("</ul>\n");
    }
    s.push_str("<h2>Cases</h2>\n");
    for c in &file.cases {
        let dir = format!("cases/{}", c.id);
        let _ = writeln!(
            s,
            "<h3 id=\"{id}\">{id}</h3><p>{frames} frames, {deg} degraded; cues on clean frames: \
             depth AbsRel {abs}, landmark F1 {f1}. <a href=\"{dir}/scenario.toml\">scenario</a></p>\
             <table><tr><th>method</th><th>frames</th><th>ATE mm</th><th>SR-5</th><th>SR-10</th>\
             <th>re-inits</th><th>recovered</th><th>files</th></tr>",
            id = esc(&c.id),
            frames = c.frames,
            deg = c.degraded_frames,
            abs = c
                .depth_absrel
                .map_or_else(|| "–".to_owned(), |v| format!("{v:.3}")),
            f1 = c
                .landmark_f1
                .map_or_else(|| "–".to_owned(), |v| format!("{v:.3}")),
        );
        for m in &c.methods {
            let events = m.recovery_frames.len();
            let recovered = m.recovery_frames.iter().flatten().count();
            let _ = writeln!(
                s,
                "<tr><td>{}</td>{}<td>{}</td><td>{recovered}/{events}</td>\
                 <td><a href=\"{dir}/{m}/errors.csv\">errors.csv</a> \
                 <a href=\"{dir}/{m}/est.tum\">est.tum</a></td></tr>",
                m.method,
                pooled_cells(&m.all),
                m.reinit_count,
                m = m.method,
            );
        }
        s.push_str("</table>\n");
        let shown = c
            .methods
            .iter()
            .find(|m| m.method == Method::Pansv2)
            .or(c.methods.first())
            .map_or("pansv2", |m| m.method.name());
        let _ = writeln!(
            s,
            "<img src=\"{dir}/errors.png\" alt=\"error over time\">\n\
             <img src=\"{dir}/trajectory_{shown}.png\" alt=\"trajectories\">\n\
             <img src=\"{dir}/success.png\" alt=\"success rates\">"
        );
    }
    s.push_str("</body></html>\n");
    s
}

/// `junit.xml`: a test case per (case, method), failed when a case bound missed, and one per
/// pooled bound of the suite.
pub(super) fn junit(file: &BenchFile, missed: &[(String, Miss)]) -> String {
    let mut report = JunitReport {
        name: format!("bronchosim bench {}", file.suite.name),
        cases: Vec::new(),
    };
    for c in &file.cases {
        for m in &c.methods {
            let place = format!("{}/{}", c.id, m.method);
            report.cases.push(JunitCase {
                name: place.clone(),
                classname: format!("bench.{}", file.suite.name),
                time_s: m.ms_total / 1e3,
                failures: m
                    .missed
                    .iter()
                    .map(|x| JunitFailure {
                        message: miss_line(&place, x),
                        detail: format!(
                            "SR-5 {:.4}, SR-10 {:.4}, ATE {:.3} mm over {} frames",
                            m.all.sr5(),
                            m.all.sr10(),
                            m.all.mean_mm(),
                            m.all.frames
                        ),
                    })
                    .collect(),
                properties: vec![
                    ("sr5".to_owned(), format!("{:.6}", m.all.sr5())),
                    ("sr10".to_owned(), format!("{:.6}", m.all.sr10())),
                    ("ate_mean_mm".to_owned(), format!("{:.6}", m.all.mean_mm())),
                ],
            });
        }
    }
    for method in file.suite.expect.keys() {
        let place = format!("suite/{method}");
        report.cases.push(JunitCase {
            name: place.clone(),
            classname: format!("bench.{}", file.suite.name),
            time_s: 0.0,
            failures: missed
                .iter()
                .filter(|(p, _)| *p == place)
                .map(|(p, x)| JunitFailure {
                    message: miss_line(p, x),
                    detail: String::new(),
                })
                .collect(),
            properties: Vec::new(),
        });
    }
    report.to_xml()
}
