//! The overlay frame of a tracked frame: the virtual view at the estimate blended with the real
//! frame, detections and projected landmarks as markers, and a header line — what a person
//! looks at to see whether the tracker is locked on.
//!
//! Text uses a built-in 3×5 pixel font (upper case, digits and `+-.:#=/_`; lower case is drawn
//! upper case), scaled with the frame so that labels stay legible from 64 to 1080 pixels; it
//! keeps the overlay free of a font dependency.

use bronchosim::labels::LandmarkLabel;
use bronchosim_tracker::cues::LandmarkDetection;

/// Detections at or above the tracker's minimum score.
const DETECTION_RGB: [u8; 3] = [60, 255, 60];
/// Detections below it (the tracker ignores them).
const WEAK_DETECTION_RGB: [u8; 3] = [30, 110, 30];
/// Landmarks projected from the estimated pose.
const PROJECTED_RGB: [u8; 3] = [0, 220, 255];
/// The line from a detection to the projection of the same branch.
const LINK_RGB: [u8; 3] = [255, 255, 255];
/// Header text.
const HEADER_RGB: [u8; 3] = [255, 255, 255];
/// Header text of a failed frame.
const ALARM_RGB: [u8; 3] = [255, 70, 70];
/// Text outline, so labels read on bright and dark walls alike.
const OUTLINE_RGB: [u8; 3] = [0, 0, 0];

/// What one overlay shows.
pub(super) struct OverlayInput<'a> {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// The real frame, interleaved sRGB (`width · height · 3` bytes; anything else counts as a
    /// black frame).
    pub real: &'a [u8],
    /// The virtual view at the estimate (`width · height` pixels; anything else counts as
    /// black).
    pub virtual_rgb: &'a [[u8; 3]],
    /// The cue source's detections.
    pub detections: &'a [LandmarkDetection],
    /// Detections below this score are drawn dim and unlabelled.
    pub min_score: f32,
    /// Every landmark's projection from the estimate (invisible ones are skipped).
    pub projected: &'a [LandmarkLabel],
    /// The header line.
    pub header: &'a str,
    /// Draw the header in the alarm colour (a failed frame).
    pub alarm: bool,
}

/// The overlay as interleaved sRGB, `width · height · 3` bytes.
pub(super) fn compose(input: &OverlayInput<'_>) -> Vec<u8> {
    let (w, h) = (input.width as usize, input.height as usize);
    let n = w * h;
    let mut canvas = Canvas {
        width: w,
        height: h,
        pixels: vec![0; n * 3],
    };
    let real_ok = input.real.len() == n * 3;
    let virtual_ok = input.virtual_rgb.len() == n;
    for i in 0..n {
        for c in 0..3 {
            let real = if real_ok { input.real[3 * i + c] } else { 0 };
            let virt = if virtual_ok {
                input.virtual_rgb[i][c]
            } else {
                0
            };
            canvas.pixels[3 * i + c] = (u16::from(real) + u16::from(virt)).div_ceil(2) as u8;
        }
    }
    let scale = text_scale(w, h);
    let radius = (3 * scale).max(2) as i64;
    let visible: Vec<&LandmarkLabel> = input.projected.iter().filter(|l| l.visible).collect();
    let finite = |d: &&LandmarkDetection| d.u.is_finite() && d.v.is_finite() && d.score.is_finite();
    // Links first, so markers and labels draw over them.
    for d in input.detections.iter().filter(finite) {
        if d.score < input.min_score {
            continue;
        }
        if let Some(p) = visible.iter().find(|p| p.branch == d.branch) {
            canvas.line(round(d.u), round(d.v), round(p.u), round(p.v), LINK_RGB);
        }
    }
    for p in &visible {
        let (u, v) = (round(p.u), round(p.v));
        canvas.ring(u, v, radius + 1, PROJECTED_RGB);
        canvas.text(
            u + radius + 3,
            v + radius - 5 * scale as i64,
            &p.branch,
            scale,
            PROJECTED_RGB,
        );
    }
    for d in input.detections.iter().filter(finite) {
        let (u, v) = (round(d.u), round(d.v));
        if d.score < input.min_score {
            canvas.square(u, v, (scale as i64 / 2).max(1), WEAK_DETECTION_RGB);
            continue;
        }
        canvas.cross(u, v, radius, DETECTION_RGB);
        let label = format!("{} {}", d.branch, score_text(d.score));
        canvas.text(
            u + radius + 2,
            v - radius - 5 * scale as i64,
            &label,
            scale,
            DETECTION_RGB,
        );
    }
    let colour = if input.alarm { ALARM_RGB } else { HEADER_RGB };
    canvas.text(1, 1, input.header, scale, colour);
    canvas.pixels
}

/// Text scale: one font pixel per 200 image pixels of the shorter side, at least 1.
fn text_scale(width: usize, height: usize) -> usize {
    (width.min(height) / 200).max(1)
}

/// A score as `.93` (two decimals, no leading zero), `1.0` for a certain detection.
fn score_text(score: f32) -> String {
    if score >= 0.995 {
        "1.0".to_owned()
    } else {
        let hundredths = (score.clamp(0.0, 1.0) * 100.0).round() as u32;
        format!(".{hundredths:02}")
    }
}

fn round(x: f32) -> i64 {
    // Pixel centres are at integers (OpenCV); far-off positions are clipped when drawn.
    x.round().clamp(-1e6, 1e6) as i64
}

/// An interleaved sRGB image to draw on; everything outside is clipped.
struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
}

impl Canvas {
    fn set(&mut self, u: i64, v: i64, rgb: [u8; 3]) {
        if u < 0 || v < 0 || u >= self.width as i64 || v >= self.height as i64 {
            return;
        }
        let i = 3 * (v as usize * self.width + u as usize);
        self.pixels[i..i + 3].copy_from_slice(&rgb);
    }

    /// A straight line (Bresenham).
    fn line(&mut self, u0: i64, v0: i64, u1: i64, v1: i64, rgb: [u8; 3]) {
        let (du, dv) = ((u1 - u0).abs(), -(v1 - v0).abs());
        let (su, sv) = (if u0 < u1 { 1 } else { -1 }, if v0 < v1 { 1 } else { -1 });
        let (mut u, mut v, mut err) = (u0, v0, du + dv);
        // Bounded by the clip range of `round`, and by the image in practice.
        for _ in 0..=(du - dv).min(8192) {
            self.set(u, v, rgb);
            if u == u1 && v == v1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dv {
                err += dv;
                u += su;
            }
            if e2 <= du {
                err += du;
                v += sv;
            }
        }
    }

    /// A one-pixel ring of radius `r` (midpoint circle).
    fn ring(&mut self, cu: i64, cv: i64, r: i64, rgb: [u8; 3]) {
        let (mut x, mut y, mut d) = (r, 0_i64, 1 - r);
        while x >= y {
            for (a, b) in [
                (x, y),
                (y, x),
                (-y, x),
                (-x, y),
                (-x, -y),
                (-y, -x),
                (y, -x),
                (x, -y),
            ] {
                self.set(cu + a, cv + b, rgb);
            }
            y += 1;
            if d < 0 {
                d += 2 * y + 1;
            } else {
                x -= 1;
                d += 2 * (y - x) + 1;
            }
        }
    }

    /// A diagonal cross of half-size `r`, outlined.
    fn cross(&mut self, cu: i64, cv: i64, r: i64, rgb: [u8; 3]) {
        for k in -r..=r {
            for (du, dv) in [(1, 0), (0, 1)] {
                self.set(cu + k + du, cv + k + dv, OUTLINE_RGB);
                self.set(cu + k + du, cv - k + dv, OUTLINE_RGB);
            }
        }
        for k in -r..=r {
            self.set(cu + k, cv + k, rgb);
            self.set(cu + k, cv - k, rgb);
        }
    }

    /// A filled square of half-size `r`.
    fn square(&mut self, cu: i64, cv: i64, r: i64, rgb: [u8; 3]) {
        for dv in -r..=r {
            for du in -r..=r {
                self.set(cu + du, cv + dv, rgb);
            }
        }
    }

    /// Text with its top-left corner at (`u`, `v`), each font pixel `scale` image pixels, with a
    /// one-pixel outline.
    fn text(&mut self, u: i64, v: i64, text: &str, scale: usize, rgb: [u8; 3]) {
        let s = scale as i64;
        for pass in [OUTLINE_RGB, rgb] {
            let mut x = u;
            for c in text.chars() {
                let rows = glyph(c);
                for (row, bits) in rows.iter().enumerate() {
                    for col in 0..3_i64 {
                        if bits >> (2 - col) & 1 == 0 {
                            continue;
                        }
                        let (px, py) = (x + col * s, v + row as i64 * s);
                        for dy in 0..s {
                            for dx in 0..s {
                                if pass == OUTLINE_RGB {
                                    for (ox, oy) in [(-1, 0), (1, 0), (0, -1), (0, 1)] {
                                        self.set(px + dx + ox, py + dy + oy, pass);
                                    }
                                } else {
                                    self.set(px + dx, py + dy, pass);
                                }
                            }
                        }
                    }
                }
                x += 4 * s;
            }
        }
    }
}

/// The 3×5 glyph of `c`: five rows, top first, three bits each (high bit = left column).
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 3, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 2, 2],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 6, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '+' => [0, 2, 7, 2, 0],
        '-' => [0, 0, 7, 0, 0],
        '.' => [0, 0, 0, 0, 2],
        ':' => [0, 2, 0, 2, 0],
        '=' => [0, 7, 0, 7, 0],
        '#' => [5, 7, 5, 7, 5],
        '/' => [1, 1, 2, 4, 4],
        '_' => [0, 0, 0, 0, 7],
        ' ' => [0; 5],
        _ => [7, 1, 2, 0, 2],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input<'a>(
        real: &'a [u8],
        virtual_rgb: &'a [[u8; 3]],
        detections: &'a [LandmarkDetection],
        projected: &'a [LandmarkLabel],
    ) -> OverlayInput<'a> {
        OverlayInput {
            width: 64,
            height: 48,
            real,
            virtual_rgb,
            detections,
            min_score: 0.5,
            projected,
            header: "",
            alarm: false,
        }
    }

    fn pixel(img: &[u8], u: usize, v: usize) -> [u8; 3] {
        let i = 3 * (v * 64 + u);
        [img[i], img[i + 1], img[i + 2]]
    }

    #[test]
    fn blends_the_real_and_virtual_views_half_and_half() {
        let real = vec![200u8; 64 * 48 * 3];
        let virt = vec![[100u8, 0, 50]; 64 * 48];
        let out = compose(&input(&real, &virt, &[], &[]));
        assert_eq!(out.len(), 64 * 48 * 3);
        assert_eq!(pixel(&out, 10, 30), [150, 100, 125]);
        // A view of the wrong size counts as black rather than panicking.
        let out = compose(&input(&real, &[], &[], &[]));
        assert_eq!(pixel(&out, 10, 30), [100, 100, 100]);
    }

    #[test]
    fn detections_and_projections_get_their_own_markers() {
        let real = vec![0u8; 64 * 48 * 3];
        let virt = vec![[0u8; 3]; 64 * 48];
        let detections = [
            LandmarkDetection {
                branch: "RMB".into(),
                score: 0.9,
                u: 20.0,
                v: 30.0,
            },
            LandmarkDetection {
                branch: "LMB".into(),
                score: 0.2,
                u: 50.0,
                v: 40.0,
            },
            LandmarkDetection {
                branch: "RB1".into(),
                score: f32::NAN,
                u: 5.0,
                v: 5.0,
            },
        ];
        let projected = [
            LandmarkLabel {
                branch: "RMB".into(),
                visible: true,
                u: 40.0,
                v: 30.0,
            },
            LandmarkLabel {
                branch: "Trachea".into(),
                visible: false,
                u: 0.0,
                v: 0.0,
            },
        ];
        let out = compose(&input(&real, &virt, &detections, &projected));
        assert_eq!(pixel(&out, 20, 30), DETECTION_RGB, "cross centre");
        assert_eq!(pixel(&out, 40, 30 - 4), PROJECTED_RGB, "ring at radius 4");
        assert_eq!(pixel(&out, 30, 30), LINK_RGB, "link between the two");
        assert_eq!(pixel(&out, 50, 40), WEAK_DETECTION_RGB, "weak detection");
        // The invisible landmark at (0, 0) and the NaN detection draw nothing there.
        assert_eq!(pixel(&out, 5, 5), [0, 0, 0]);
    }

    #[test]
    fn text_draws_glyph_pixels_with_an_outline() {
        let mut canvas = Canvas {
            width: 16,
            height: 8,
            pixels: vec![128; 16 * 8 * 3],
        };
        canvas.text(1, 1, "1", 1, [255, 0, 0]);
        let at = |u: usize, v: usize| {
            let i = 3 * (v * 16 + u);
            [canvas.pixels[i], canvas.pixels[i + 1], canvas.pixels[i + 2]]
        };
        // '1' = rows 010, 110, 010, 010, 111 from (1, 1).
        assert_eq!(at(2, 1), [255, 0, 0]);
        assert_eq!(at(1, 2), [255, 0, 0]);
        assert_eq!(at(3, 5), [255, 0, 0]);
        assert_eq!(at(1, 1), OUTLINE_RGB, "beside a lit pixel");
        assert_eq!(at(10, 6), [128, 128, 128], "untouched");
        // Unknown characters get the `?` glyph, lower case the upper case one.
        assert_eq!(glyph('~'), glyph('?'));
        assert_eq!(glyph('b'), glyph('B'));
    }

    #[test]
    fn scores_read_as_two_decimals() {
        assert_eq!(score_text(0.934), ".93");
        assert_eq!(score_text(0.05), ".05");
        assert_eq!(score_text(1.0), "1.0");
        assert_eq!(text_scale(64, 64), 1);
        assert_eq!(text_scale(1920, 1080), 5);
    }
}
