//! 8-bit sRGB codes by table: the exact nearest code of the transfer curves, without a `powf`
//! or `expf` per channel.
//!
//! Both curves the CPU renderer and the artifacts quantise are monotone, so the 8-bit code of
//! `x` is the number of code boundaries at or below `x`. [`CodeTable`] holds the 255 boundaries
//! (each the smallest `f32` at or above the real boundary, found in f64) and, to avoid a binary
//! search, the code at the start of each 1/128-octave bin of `x`: one load, then one or two
//! comparisons. Each result is the nearest code of the real-number curve (round half up); the
//! f32 formulas of [`super::shading`], which the WGSL shader mirrors, round `powf`/`expf` on
//! the way and so land one code off on a few values in a million (8 and 14 of 2,000,000 evenly
//! spaced values of linear light and of exposed radiance).

use std::sync::OnceLock;

/// Bits of an `f32` dropped to find its bin: 23 − 16 = 7 mantissa bits remain, 128 bins an
/// octave. The steepest curve here gains ≈ 0.6 codes per bin, so a bin spans at most two codes.
const BIN_SHIFT: u32 = 16;

/// The 8-bit code of a monotone curve, by its boundaries.
pub(crate) struct CodeTable {
    /// `boundary[k]` (`k` in 1..=255): the smallest `x` whose code is at least `k`;
    /// `boundary[0]` is unused and `boundary[256]` is `+∞`, so the search needs no bounds check.
    boundary: [f32; 257],
    /// The code of the first `x` of bin `i` (bins start at `boundary[1]`).
    bin_code: Vec<u8>,
}

/// The smallest `f32` at or above `x` (finite and positive).
fn f32_at_or_above(x: f64) -> f32 {
    let f = x as f32;
    if f64::from(f) < x { f.next_up() } else { f }
}

impl CodeTable {
    /// A table for the curve whose code reaches `k` at `boundary_of(k)` (real, increasing in
    /// `k`, positive).
    fn new(boundary_of: impl Fn(u32) -> f64) -> CodeTable {
        let mut boundary = [f32::INFINITY; 257];
        for k in 1..=255 {
            boundary[k as usize] = f32_at_or_above(boundary_of(k));
        }
        let first = boundary[1].to_bits();
        let bins = ((boundary[255].to_bits() - first) >> BIN_SHIFT) as usize + 1;
        let bin_code = (0..bins)
            .map(|i| {
                let x = f32::from_bits(first + ((i as u32) << BIN_SHIFT));
                // Codes whose boundary is at or below x.
                boundary[1..=255].partition_point(|&b| b <= x) as u8
            })
            .collect();
        CodeTable { boundary, bin_code }
    }

    /// The code of `x`: 0 below the first boundary (negative and NaN included), 255 from the
    /// last.
    #[inline]
    pub(crate) fn code(&self, x: f32) -> u8 {
        if x.is_nan() || x < self.boundary[1] {
            return 0;
        }
        if x >= self.boundary[255] {
            return 255;
        }
        let bin = ((x.to_bits() - self.boundary[1].to_bits()) >> BIN_SHIFT) as usize;
        let mut code = self.bin_code[bin] as usize;
        while x >= self.boundary[code + 1] {
            code += 1;
        }
        code as u8
    }
}

/// Linear light where the sRGB curve (IEC 61966-2-1) reaches `encoded` in `[0, 1]`.
fn srgb_inverse(encoded: f64) -> f64 {
    if encoded <= 0.040_45 {
        encoded / 12.92
    } else {
        ((encoded + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear light where the 8-bit sRGB code reaches `k`: the curve at `(k − ½)/255`.
fn linear_boundary(k: u32) -> f64 {
    srgb_inverse((f64::from(k) - 0.5) / 255.0)
}

/// The table of linear light in `[0, 1]` → sRGB code.
fn linear_table() -> &'static CodeTable {
    static TABLE: OnceLock<CodeTable> = OnceLock::new();
    TABLE.get_or_init(|| CodeTable::new(linear_boundary))
}

/// The table of exposed radiance `x = exposure · radiance` → code of the tone curve
/// `1 − exp(−x)` then sRGB.
fn exposed_table() -> &'static CodeTable {
    static TABLE: OnceLock<CodeTable> = OnceLock::new();
    TABLE.get_or_init(|| CodeTable::new(|k| -(-linear_boundary(k)).ln_1p()))
}

/// Linear light → nearest 8-bit sRGB code (clamped to `[0, 1]`; NaN gives 0).
#[inline]
pub(crate) fn linear_to_srgb8(linear: f32) -> u8 {
    linear_table().code(linear)
}

/// Tone-maps and encodes linear radiance to 8-bit sRGB: the nearest code of
/// `linear_to_srgb(tone_map(radiance, exposure))` computed exactly, by table (negative and NaN
/// radiance give 0). The shader evaluates that f32 chain itself and lands one code off on a few
/// values in a million (14 of 2,000,000 evenly spaced radiances).
#[inline]
pub fn encode_srgb8(radiance: [f32; 3], exposure: f32) -> [u8; 3] {
    let table = exposed_table();
    radiance.map(|r| table.code(exposure * r.max(0.0)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::shading::{linear_to_srgb, tone_map};

    /// The real-number code of linear light, in f64, and how far it lies from the nearest code
    /// boundary (in codes).
    fn exact_linear(l: f64) -> (u8, f64) {
        let l = l.clamp(0.0, 1.0);
        let s = if l <= 0.003_130_8 {
            12.92 * l
        } else {
            1.055 * l.powf(1.0 / 2.4) - 0.055
        };
        let v = s * 255.0 + 0.5;
        (v.floor().clamp(0.0, 255.0) as u8, (v - v.round()).abs())
    }

    /// Values spread over every octave the codes use, plus each boundary and its neighbours.
    fn probes(table: &CodeTable) -> Vec<f32> {
        let mut xs: Vec<f32> = (0..200_000)
            .map(|i| 1e-6 * 10f32.powf(7.5 * i as f32 / 200_000.0))
            .collect();
        for &b in &table.boundary[1..=255] {
            xs.extend([b.next_down(), b, b.next_up()]);
        }
        xs.extend([
            0.0,
            -1.0,
            f32::NAN,
            f32::INFINITY,
            f32::MAX,
            1.0,
            2.0,
            1e-30,
        ]);
        xs
    }

    #[test]
    fn linear_codes_are_the_nearest_codes_of_the_real_curve() {
        let table = linear_table();
        let mut off_by_one = 0usize;
        let xs = probes(table);
        for &x in &xs {
            let got = linear_to_srgb8(x);
            let (want, margin) = if x.is_nan() {
                (0, 1.0)
            } else {
                exact_linear(f64::from(x))
            };
            // Within 1e-9 codes of a rounding boundary the f64 evaluation itself may decide.
            if margin > 1e-9 {
                assert_eq!(got, want, "x = {x:e}");
            }
            // The f32 formula agrees within one code.
            let formula = (linear_to_srgb(x) * 255.0 + 0.5) as u8;
            assert!(
                got.abs_diff(formula) <= 1,
                "x = {x:e}: {got} against {formula}"
            );
            off_by_one += usize::from(got != formula);
        }
        // Only values next to a boundary may round the other way in f32.
        assert!(off_by_one <= 2 * 255, "{off_by_one} of {} differ", xs.len());
        // Monotone, all codes reached.
        let mut last = 0;
        let mut seen = [false; 256];
        for i in 0..=100_000 {
            let c = linear_to_srgb8(i as f32 / 100_000.0);
            assert!(c >= last);
            last = c;
            seen[c as usize] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }

    #[test]
    fn exposed_codes_follow_the_tone_curve_then_srgb() {
        let table = exposed_table();
        let xs = probes(table);
        let mut differ = 0usize;
        for &x in &xs {
            let got = table.code(x);
            if !x.is_nan() && x >= 0.0 {
                let tone = -(-f64::from(x)).exp_m1();
                let (want, margin) = exact_linear(tone);
                if margin > 1e-9 {
                    assert_eq!(got, want, "x = {x:e}");
                }
            }
            // The shader's f32 chain: tone map then sRGB, at exposure 1.
            let formula = (linear_to_srgb(tone_map(x, 1.0)) * 255.0 + 0.5) as u8;
            assert!(
                got.abs_diff(formula) <= 1,
                "x = {x:e}: {got} against {formula}"
            );
            differ += usize::from(got != formula);
        }
        assert!(differ <= 2 * 255, "{differ} of {} differ", xs.len());
        assert_eq!(encode_srgb8([0.0, 1e9, f32::NAN], 1.0), [0, 255, 0]);
        assert_eq!(
            encode_srgb8([-5.0, f32::INFINITY, 0.5], 2.0),
            [0, 255, table.code(1.0)]
        );
    }

    #[test]
    fn a_bin_spans_at_most_two_codes() {
        for table in [linear_table(), exposed_table()] {
            let first = table.boundary[1].to_bits();
            for (i, w) in table.bin_code.windows(2).enumerate() {
                assert!(
                    w[1] >= w[0] && w[1] - w[0] <= 2,
                    "bin {i}: {} to {}",
                    w[0],
                    w[1]
                );
            }
            assert_eq!(table.code(f32::from_bits(first)), 1);
        }
    }
}
