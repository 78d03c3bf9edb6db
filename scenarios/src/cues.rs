//! The `[cues]` section and the cue source a closed-loop run builds from it.
//!
//! By default both cues are ground truth perturbed the way networks err (`[cues.depth]`,
//! `[cues.landmarks]`, [`PerturbedCues`]). `[cues.onnx_depth]` replaces the perturbed depth by
//! an ONNX depth network on the rendered RGB frames, `[cues.onnx_landmarks]` the perturbed
//! landmarks by an ONNX landmark network; the other cue stays perturbed ([`CombinedCues`]).
//!
//! Model and sidecar paths are relative to the scenario file's folder (like `airway.path`), or
//! `bundled:NAME` for a model compiled into bronchosim ([`BUNDLED_MODELS`]), which is how the
//! bundled library's scenarios name theirs: they work from any folder, by name or as a file.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use bronchosim::anatomy::AirwayTree;
use bronchosim_tracker::cues::{
    CombinedCues, CueParamError, CueSource, DepthNoiseParams, DepthOutput, LandmarkNoiseParams,
    OnnxDepthParams, OnnxLandmarkParams, PerturbedCueParams, PerturbedCues, RgbFrame,
};
use serde::{Deserialize, Serialize};

use crate::error::Problem;

/// The prefix of a path that names a bundled model or sidecar.
pub const BUNDLED_PREFIX: &str = "bundled:";

/// A model compiled into bronchosim: the fixtures of `tools/onnx_fixtures/`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BundledModel {
    /// What follows `bundled:` in a scenario.
    pub name: &'static str,
    /// The file it was made as, for messages.
    pub file: &'static str,
    /// The ONNX file's bytes.
    pub onnx: &'static [u8],
    /// The names sidecar of a landmark model (JSON), if it is one.
    pub names: Option<&'static str>,
    /// What a depth model outputs (the command line's default for it); `None` for a landmark
    /// model.
    pub depth_output: Option<DepthOutput>,
}

/// The bundled models: `bundled:depth-inverse-square` (relative depth from the inverse-square
/// law of the tip's light; output `"depth"`, any input size) and `bundled:landmarks-clip` (a
/// fixture on 16-frame clips of 224×224 whose rows are Trachea, RMB, LMB; its sidecar is
/// `bundled:landmarks-clip` too). See `tools/onnx_fixtures/README.md`.
pub const BUNDLED_MODELS: [BundledModel; 2] = [
    BundledModel {
        name: "depth-inverse-square",
        file: "tools/onnx_fixtures/depth_inverse_square.onnx",
        onnx: include_bytes!("../../tools/onnx_fixtures/depth_inverse_square.onnx"),
        names: None,
        depth_output: Some(DepthOutput::Depth),
    },
    BundledModel {
        name: "landmarks-clip",
        file: "tools/onnx_fixtures/landmarks_clip.onnx",
        onnx: include_bytes!("../../tools/onnx_fixtures/landmarks_clip.onnx"),
        names: Some(include_str!(
            "../../tools/onnx_fixtures/landmarks_clip.names.json"
        )),
        depth_output: None,
    },
];

/// What a depth model outputs when the command line does not say: a bundled model's own kind
/// (`depth` for `depth-inverse-square`), `disparity` for a model file (what
/// Depth-Anything-style networks give).
pub fn default_depth_output(model: &Path) -> DepthOutput {
    model
        .to_str()
        .and_then(|p| p.strip_prefix(BUNDLED_PREFIX))
        .and_then(|name| BUNDLED_MODELS.iter().find(|m| m.name == name))
        .and_then(|m| m.depth_output)
        .unwrap_or(DepthOutput::Disparity)
}

/// The scenario field that names the model behind the cue source called `source_name`
/// (`onnx-depth` → `cues.onnx_depth.model`), for messages about a model that misbehaves while
/// running; `None` for a source without a model file.
pub fn model_field(source_name: &str) -> Option<&'static str> {
    match source_name {
        "onnx-depth" => Some("cues.onnx_depth.model"),
        "onnx-landmarks" => Some("cues.onnx_landmarks.model"),
        _ => None,
    }
}

/// The `[cues]` section: perturbed-truth cue models, and optionally ONNX networks in their
/// place (see the module docs).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CueSpec {
    /// `[cues.depth]`: how true depth is perturbed (unused with `onnx_depth`).
    pub depth: DepthNoiseParams,
    /// `[cues.landmarks]`: how true landmarks are perturbed (unused with `onnx_landmarks`).
    pub landmarks: LandmarkNoiseParams,
    /// `[cues.onnx_depth]`: an ONNX depth network on the RGB frames instead.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub onnx_depth: Option<OnnxDepthParams>,
    /// `[cues.onnx_landmarks]`: an ONNX landmark network on clips of RGB frames instead.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub onnx_landmarks: Option<OnnxLandmarkParams>,
}

fn field_problem(e: CueParamError) -> Problem {
    match e {
        CueParamError::Invalid {
            field,
            value,
            allowed,
        } => Problem::OutOfRange {
            field: format!("cues.{field}"),
            value,
            allowed,
        },
    }
}

impl CueSpec {
    /// The perturbed-truth part, as the tracker's [`PerturbedCues`] takes it.
    pub fn perturbed(&self) -> PerturbedCueParams {
        PerturbedCueParams {
            depth: self.depth.clone(),
            landmarks: self.landmarks.clone(),
        }
    }

    /// Checks every field (errors name `cues.…`), that a perturbed table is not set beside the
    /// ONNX table that replaces it, and that `bundled:` names exist.
    pub fn validate(&self) -> Result<(), Problem> {
        self.perturbed().validate().map_err(field_problem)?;
        if let Some(onnx) = &self.onnx_depth {
            onnx.validate().map_err(field_problem)?;
            if self.depth != DepthNoiseParams::default() {
                return Err(Problem::Conflict {
                    field: "cues.depth".to_owned(),
                    other: "cues.onnx_depth".to_owned(),
                    reason: "the depth comes from the ONNX model, so it is not perturbed; \
                             remove [cues.depth] or [cues.onnx_depth]"
                        .to_owned(),
                });
            }
            check_bundled("cues.onnx_depth.model", &onnx.model, false)?;
        }
        if let Some(onnx) = &self.onnx_landmarks {
            onnx.validate().map_err(field_problem)?;
            if self.landmarks != LandmarkNoiseParams::default() {
                return Err(Problem::Conflict {
                    field: "cues.landmarks".to_owned(),
                    other: "cues.onnx_landmarks".to_owned(),
                    reason: "the landmarks come from the ONNX model, so they are not \
                             perturbed; remove [cues.landmarks] or [cues.onnx_landmarks]"
                        .to_owned(),
                });
            }
            check_bundled("cues.onnx_landmarks.model", &onnx.model, false)?;
            check_bundled("cues.onnx_landmarks.names", &onnx.names, true)?;
        }
        Ok(())
    }
}

/// The bundled model a `bundled:NAME` path names (`Ok(None)` for an ordinary path).
fn bundled(field: &str, path: &Path, names: bool) -> Result<Option<BundledModel>, Problem> {
    let Some(name) = path.to_str().and_then(|p| p.strip_prefix(BUNDLED_PREFIX)) else {
        return Ok(None);
    };
    let found = BUNDLED_MODELS
        .iter()
        .find(|m| m.name == name && (!names || m.names.is_some()));
    match found {
        Some(m) => Ok(Some(*m)),
        None => Err(Problem::OutOfRange {
            field: field.to_owned(),
            value: format!("{:?}", path.display().to_string()),
            allowed: format!(
                "a path relative to the scenario file, or one of {}",
                BUNDLED_MODELS
                    .iter()
                    .filter(|m| !names || m.names.is_some())
                    .map(|m| format!("`{BUNDLED_PREFIX}{}`", m.name))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }),
    }
}

fn check_bundled(field: &str, path: &Path, names: bool) -> Result<(), Problem> {
    bundled(field, path, names).map(|_| ())
}

/// Checks that the model and names files of the ONNX tables exist (relative to
/// `scenario_dir`; `bundled:` names always do), for `bronchosim scenarios check`: a run would
/// find a missing one only after building its airway.
pub fn check_files(spec: &CueSpec, scenario_dir: &Path) -> Result<(), Problem> {
    let mut files: Vec<(&str, &Path, bool)> = Vec::new();
    if let Some(d) = &spec.onnx_depth {
        files.push(("cues.onnx_depth.model", &d.model, false));
    }
    if let Some(l) = &spec.onnx_landmarks {
        files.push(("cues.onnx_landmarks.model", &l.model, false));
        files.push(("cues.onnx_landmarks.names", &l.names, true));
    }
    for (field, path, names) in files {
        if bundled(field, path, names)?.is_some() {
            continue;
        }
        let resolved = resolve(path, scenario_dir);
        if !resolved.is_file() {
            return Err(Problem::OutOfRange {
                field: field.to_owned(),
                value: format!("{:?}", path.display().to_string()),
                allowed: format!(
                    "an existing file (relative to the scenario file's folder) or a `bundled:` \
                     name; there is no file at {}",
                    resolved.display()
                ),
            });
        }
    }
    Ok(())
}

/// `path` as written in the scenario, relative to `scenario_dir` unless absolute.
fn resolve(path: &Path, scenario_dir: &Path) -> PathBuf {
    if path.is_absolute() {
        path.to_path_buf()
    } else {
        scenario_dir.join(path)
    }
}

/// The cue source of a closed-loop run: perturbed truth for frames of `frame_width`×
/// `frame_height`, seeded by `seed`, with identity swaps between siblings of `tree`; with the
/// ONNX models of `spec` in place of the cues they replace. Relative model paths start at
/// `scenario_dir`. A model that cannot be loaded is a [`Problem`] naming the field, whose
/// message ends with the file.
pub fn cue_source(
    spec: &CueSpec,
    frame_width: u32,
    frame_height: u32,
    seed: u64,
    tree: &AirwayTree,
    scenario_dir: &Path,
) -> Result<Box<dyn CueSource + Send>, Problem> {
    spec.validate()?;
    let mut perturbed = spec.perturbed();
    perturbed.depth.enabled &= spec.onnx_depth.is_none();
    perturbed.landmarks.enabled &= spec.onnx_landmarks.is_none();
    let truth: Box<dyn CueSource + Send> = Box::new(
        PerturbedCues::new(&perturbed, frame_width, frame_height, seed)
            .map_err(field_problem)?
            .with_tree(tree),
    );
    let depth = match &spec.onnx_depth {
        Some(p) => Some(onnx::depth(p, scenario_dir)?),
        None => None,
    };
    let landmarks = match &spec.onnx_landmarks {
        Some(p) => Some(onnx::landmarks(p, scenario_dir)?),
        None => None,
    };
    Ok(match (depth, landmarks) {
        (None, None) => truth,
        (Some(d), None) => Box::new(CombinedCues::new(d, truth)),
        (None, Some(l)) => Box::new(CombinedCues::new(truth, l)),
        (Some(d), Some(l)) => Box::new(CombinedCues::new(d, l)),
    })
}

#[cfg(feature = "onnx")]
mod onnx {
    //! Loading the ONNX models of a `[cues]` section.

    use std::path::Path;

    use bronchosim_tracker::cues::onnx::{OnnxDepthCue, OnnxError, OnnxLandmarkCue};
    use bronchosim_tracker::cues::{CueSource, OnnxDepthParams, OnnxLandmarkParams};

    use super::{bundled, resolve};
    use crate::error::Problem;

    fn load_problem(field: &str, e: impl std::fmt::Display) -> Problem {
        Problem::WrongType {
            field: field.to_owned(),
            message: e.to_string(),
        }
    }

    /// The depth network of `[cues.onnx_depth]`.
    pub(super) fn depth(
        p: &OnnxDepthParams,
        scenario_dir: &Path,
    ) -> Result<Box<dyn CueSource + Send>, Problem> {
        const FIELD: &str = "cues.onnx_depth.model";
        let cue = match bundled(FIELD, &p.model, false)? {
            Some(m) => OnnxDepthCue::from_bytes(m.onnx, p),
            None => OnnxDepthCue::load(&OnnxDepthParams {
                model: resolve(&p.model, scenario_dir),
                ..p.clone()
            }),
        }
        .map_err(|e| load_problem(FIELD, e))?;
        Ok(Box::new(cue))
    }

    /// The landmark network of `[cues.onnx_landmarks]`.
    pub(super) fn landmarks(
        p: &OnnxLandmarkParams,
        scenario_dir: &Path,
    ) -> Result<Box<dyn CueSource + Send>, Problem> {
        const FIELD: &str = "cues.onnx_landmarks.model";
        let model = bundled(FIELD, &p.model, false)?;
        let names = bundled("cues.onnx_landmarks.names", &p.names, true)?;
        let resolved = OnnxLandmarkParams {
            model: resolve(&p.model, scenario_dir),
            names: resolve(&p.names, scenario_dir),
            ..p.clone()
        };
        let cue = match (model, names) {
            (None, None) => OnnxLandmarkCue::load(&resolved),
            (model, names) => {
                let model_bytes = match model {
                    Some(m) => m.onnx.to_vec(),
                    None => std::fs::read(&resolved.model).map_err(|e| {
                        load_problem(
                            FIELD,
                            format!(
                                "cannot read the ONNX model ({e}): {}",
                                resolved.model.display()
                            ),
                        )
                    })?,
                };
                let names_text = match names.and_then(|m| m.names) {
                    Some(text) => text.to_owned(),
                    None => std::fs::read_to_string(&resolved.names).map_err(|e| {
                        load_problem(
                            "cues.onnx_landmarks.names",
                            format!("cannot read it ({e}): {}", resolved.names.display()),
                        )
                    })?,
                };
                let shown = OnnxLandmarkParams {
                    model: if model.is_some() {
                        p.model.clone()
                    } else {
                        resolved.model.clone()
                    },
                    names: if names.is_some() {
                        p.names.clone()
                    } else {
                        resolved.names.clone()
                    },
                    ..p.clone()
                };
                OnnxLandmarkCue::from_bytes(&model_bytes, &names_text, &shown)
            }
        }
        .map_err(|e| {
            let field = match e {
                OnnxError::Names { .. } => "cues.onnx_landmarks.names",
                _ => FIELD,
            };
            load_problem(field, e)
        })?;
        Ok(Box::new(cue))
    }
}

#[cfg(not(feature = "onnx"))]
mod onnx {
    //! A build without ONNX support refuses ONNX cue sections.

    use std::path::Path;

    use bronchosim_tracker::cues::{CueSource, OnnxDepthParams, OnnxLandmarkParams};

    use crate::error::Problem;

    fn no_onnx(field: &str) -> Problem {
        Problem::WrongType {
            field: field.to_owned(),
            message: "this bronchosim was built without ONNX support (feature `onnx` of \
                      bronchosim-scenarios)"
                .to_owned(),
        }
    }

    pub(super) fn depth(
        _: &OnnxDepthParams,
        _: &Path,
    ) -> Result<Box<dyn CueSource + Send>, Problem> {
        Err(no_onnx("cues.onnx_depth"))
    }

    pub(super) fn landmarks(
        _: &OnnxLandmarkParams,
        _: &Path,
    ) -> Result<Box<dyn CueSource + Send>, Problem> {
        Err(no_onnx("cues.onnx_landmarks"))
    }
}

/// The last frames a cue source sees (oldest first): RGB8 pixels of `width × height` frames,
/// at most `len` of them (at least one).
pub(crate) struct Clip {
    frames: VecDeque<Vec<u8>>,
    width: u32,
    height: u32,
    len: usize,
}

impl Clip {
    /// An empty clip for a source that looks at `len` frames.
    pub(crate) fn new(width: u32, height: u32, len: usize) -> Clip {
        Clip {
            frames: VecDeque::new(),
            width,
            height,
            len: len.max(1),
        }
    }

    /// Adds the newest frame, dropping the oldest past the clip's length.
    pub(crate) fn push(&mut self, pixels: Vec<u8>) {
        self.frames.push_back(pixels);
        while self.frames.len() > self.len {
            self.frames.pop_front();
        }
    }

    /// The frames as the cue source takes them, oldest first.
    pub(crate) fn views(&self) -> Vec<RgbFrame<'_>> {
        self.frames
            .iter()
            .map(|pixels| RgbFrame {
                width: self.width,
                height: self.height,
                pixels,
            })
            .collect()
    }

    /// The newest frame's pixels (empty before the first).
    pub(crate) fn newest(&self) -> &[u8] {
        self.frames.back().map_or(&[][..], Vec::as_slice)
    }
}

#[cfg(test)]
mod tests {
    use bronchosim::anatomy::{TreeParams, grow};

    use super::*;
    use crate::{ScenarioError, from_str};

    const BASE: &str = "schema = 1

[scenario]
name = \"t\"
seed = 7

[flight]
kind = \"route\"
route = [\"Trachea\", \"RMB\"]
duration_s = 4.0
";

    fn parse(extra: &str) -> Result<crate::Scenario, ScenarioError> {
        from_str(&format!("{BASE}{extra}"), "t.toml")
    }

    fn field_of(extra: &str) -> (String, String) {
        let err = parse(extra).expect_err("refused");
        (err.field().unwrap_or_default().to_owned(), err.to_string())
    }

    #[test]
    fn the_bundled_depth_model_defaults_to_depth_any_other_to_disparity() {
        assert_eq!(
            default_depth_output(Path::new("bundled:depth-inverse-square")),
            DepthOutput::Depth
        );
        for other in [
            "models/endoomni.onnx",
            "bundled:landmarks-clip",
            "bundled:nothing",
        ] {
            assert_eq!(
                default_depth_output(Path::new(other)),
                DepthOutput::Disparity,
                "{other}"
            );
        }
    }

    #[test]
    fn onnx_tables_read_with_defaults_and_round_trip() {
        let s = parse(
            "\n[cues.onnx_depth]\nmodel = \"models/d.onnx\"\n\n[cues.onnx_landmarks]\n\
             model = \"bundled:landmarks-clip\"\nnames = \"bundled:landmarks-clip\"\n\
             clip_len = 8\nchannels = \"bgr\"\n",
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let d = s.cues.onnx_depth.as_ref().expect("depth table");
        assert_eq!((d.input_width, d.input_height), (378, 378));
        assert_eq!(d.output, bronchosim_tracker::cues::DepthOutput::Disparity);
        let l = s.cues.onnx_landmarks.as_ref().expect("landmark table");
        assert_eq!((l.clip_len, l.input_width), (8, 224));
        assert_eq!(l.channels, bronchosim_tracker::cues::ChannelOrder::Bgr);
        let text = s.to_toml().expect("writes");
        assert_eq!(from_str(&text, "again.toml").expect("reads back"), s);
        // Without the ONNX tables nothing is written for them.
        let plain = parse("").expect("base").to_toml().expect("writes");
        assert!(!plain.contains("onnx"), "{plain}");
    }

    #[test]
    fn onnx_table_errors_name_the_field() {
        let (field, msg) = field_of("\n[cues.onnx_depth]\nmodel = \"d.onnx\"\nsize = 3\n");
        assert_eq!(field, "cues.onnx_depth.size", "{msg}");
        assert!(msg.contains("input_width"), "{msg}");
        let (field, msg) = field_of("\n[cues.onnx_depth]\ninput_width = 3\n");
        assert_eq!(field, "cues.onnx_depth.model", "{msg}");
        let (field, msg) = field_of("\n[cues.onnx_depth]\nmodel = \"d.onnx\"\ninput_width = 0\n");
        assert_eq!(field, "cues.onnx_depth.input_width", "{msg}");
        assert!(msg.contains("1..=4096"), "{msg}");
        let (field, msg) =
            field_of("\n[cues.onnx_depth]\nmodel = \"d.onnx\"\noutput = \"inverse\"\n");
        assert_eq!(field, "cues.onnx_depth.output", "{msg}");
        assert!(msg.contains("disparity"), "{msg}");
        let (field, msg) = field_of(
            "\n[cues.onnx_landmarks]\nmodel = \"l.onnx\"\nnames = \"n.json\"\nmin_score = 2\n",
        );
        assert_eq!(field, "cues.onnx_landmarks.min_score", "{msg}");
        let (field, msg) = field_of("\n[cues.onnx_depth]\nmodel = \"bundled:nope\"\n");
        assert_eq!(field, "cues.onnx_depth.model", "{msg}");
        assert!(msg.contains("bundled:depth-inverse-square"), "{msg}");
        let (field, msg) =
            field_of("\n[cues.depth]\nnoise = 0.2\n\n[cues.onnx_depth]\nmodel = \"d.onnx\"\n");
        assert_eq!(field, "cues.depth", "{msg}");
        assert!(msg.contains("cues.onnx_depth"), "{msg}");
    }

    #[cfg(feature = "onnx")]
    #[test]
    fn cue_source_loads_bundled_and_file_models_and_names_bad_ones() {
        use bronchosim_tracker::cues::{CueInput, RgbFrame};
        let tree = grow(&TreeParams::adult(), 7).expect("grows");
        let here = Path::new(env!("CARGO_MANIFEST_DIR"));
        let s = parse("\n[cues.onnx_depth]\nmodel = \"bundled:depth-inverse-square\"\ninput_width = 32\ninput_height = 32\n")
            .expect("valid");
        let mut source =
            cue_source(&s.cues, 48, 40, 1, &tree, Path::new("/nonexistent")).expect("bundled");
        assert_eq!(source.name(), "onnx-depth+perturbed");
        let pixels = vec![90u8; 48 * 40 * 3];
        let clip = [RgbFrame {
            width: 48,
            height: 40,
            pixels: &pixels,
        }];
        let input = CueInput {
            index: 0,
            t_s: 0.0,
            clip: &clip,
            truth: None,
        };
        // The ONNX depth needs no truth; the perturbed landmarks do, so the frame fails.
        assert!(source.cues(&input).is_err());
        // A file path is relative to the scenario's folder.
        let s = parse(
            "\n[cues.onnx_landmarks]\nmodel = \"../tools/onnx_fixtures/landmarks_clip.onnx\"\n\
             names = \"bundled:landmarks-clip\"\n",
        )
        .expect("valid");
        let source = cue_source(&s.cues, 48, 40, 1, &tree, here).expect("file model");
        assert_eq!(source.clip_len(), 16);
        let s = parse("\n[cues.onnx_depth]\nmodel = \"missing.onnx\"\n").expect("valid");
        let Err(err) = cue_source(&s.cues, 48, 40, 1, &tree, here) else {
            panic!("a missing file is refused");
        };
        assert_eq!(err.field(), "cues.onnx_depth.model");
        let msg = err.to_string();
        assert!(
            msg.ends_with(&here.join("missing.onnx").display().to_string()),
            "{msg}"
        );
        let s = parse(
            "\n[cues.onnx_landmarks]\nmodel = \"bundled:landmarks-clip\"\n\
             names = \"missing.json\"\n",
        )
        .expect("valid");
        let Err(err) = cue_source(&s.cues, 48, 40, 1, &tree, here) else {
            panic!("a missing file is refused");
        };
        assert_eq!(err.field(), "cues.onnx_landmarks.names", "{err}");
    }

    #[test]
    fn without_onnx_tables_the_source_is_the_perturbed_one() {
        let tree = grow(&TreeParams::adult(), 7).expect("grows");
        let s = parse("").expect("valid");
        let source = cue_source(&s.cues, 48, 40, 1, &tree, Path::new(".")).expect("perturbed");
        assert_eq!(
            source.name(),
            bronchosim_tracker::cues::PERTURBED_SOURCE_NAME
        );
    }
}
