//! Cues from two sources: depth from one, landmarks from the other (an ONNX depth network
//! with perturbed-truth landmarks, say).

use super::{CueError, CueInput, CueSource, Cues};

/// A cue source that takes the depth map of one source and the landmark detections of another.
/// Its clip is the longer of the two; each source sees the tail it asked for. Both sources are
/// asked every frame (so stateful sources stay in step); if either fails, the frame fails with
/// the first error.
pub struct CombinedCues {
    depth: Box<dyn CueSource + Send>,
    landmarks: Box<dyn CueSource + Send>,
    name: String,
}

impl CombinedCues {
    /// Depth from `depth`, landmarks from `landmarks`; named `"{depth}+{landmarks}"`.
    pub fn new(depth: Box<dyn CueSource + Send>, landmarks: Box<dyn CueSource + Send>) -> Self {
        let name = format!("{}+{}", depth.name(), landmarks.name());
        Self {
            depth,
            landmarks,
            name,
        }
    }
}

impl std::fmt::Debug for CombinedCues {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CombinedCues")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

/// `input` with its clip cut to the last `len` frames (at least one).
fn tail<'a>(input: &CueInput<'a>, len: usize) -> CueInput<'a> {
    let keep = len.max(1).min(input.clip.len());
    CueInput {
        clip: &input.clip[input.clip.len() - keep..],
        ..*input
    }
}

impl CueSource for CombinedCues {
    fn name(&self) -> &str {
        &self.name
    }

    fn clip_len(&self) -> usize {
        self.depth.clip_len().max(self.landmarks.clip_len())
    }

    fn cues(&mut self, input: &CueInput<'_>) -> Result<Cues, CueError> {
        let depth = self.depth.cues(&tail(input, self.depth.clip_len()));
        let landmarks = self.landmarks.cues(&tail(input, self.landmarks.clip_len()));
        Ok(Cues {
            depth: depth?.depth,
            landmarks: landmarks?.landmarks,
        })
    }
}
