//! Drawing the artifacts onto a clean frame: one stage per kind, each recording the pixels it
//! changed in the mask.

use std::collections::BTreeSet;
use std::sync::Mutex;

use glam::{Vec2, Vec3};
use noise::{NoiseFn, Perlin};
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use super::blur::{encode, srgb_to_linear_lut};
use super::degraded::{DegradedThresholds, is_degraded};
use super::schedule::ActiveArtifact;
use super::spec::ArtifactKind;
use crate::camera::{Camera, RayTable};
use crate::render::Frame;
use crate::render::shading::smoothstep;
use crate::seed;

/// The near limit of the bronchoscope's depth of field, mm: walls closer than this blur under a
/// Defocus event (bronchoscopes focus from about 3 mm to 50 mm).
pub const FOCUS_NEAR_MM: f32 = 3.0;

/// Everything [`apply`] needs about one frame.
#[derive(Clone, Copy, Debug)]
pub struct ArtifactInput<'a> {
    /// The camera the frame was rendered with (same width and height).
    pub camera: &'a Camera,
    /// The frame's index in the flight: seeds the per-frame noise.
    pub frame_index: u64,
    /// The frame's time, seconds.
    pub t_s: f64,
    /// The scenario seed.
    pub seed: u64,
    /// Sharp clean render with depth and normals.
    pub clean: &'a Frame,
    /// Accumulated sub-frames (8-bit sRGB, `width × height × 3`) if the shutter was open for a
    /// while; `None` = no motion blur.
    pub blurred_rgb: Option<&'a [u8]>,
    /// Projected motion during the shutter, pixels ([`super::blur_length_px`]).
    pub blur_px: f32,
    /// The flight says the tip touches the wall: forces red-out over the whole frame.
    pub wall_contact: bool,
}

/// A frame with artifacts, its mask, and whether it counts as degraded.
#[derive(Clone, Debug, PartialEq)]
pub struct Degraded {
    /// 8-bit sRGB, `width × height × 3`.
    pub rgb: Vec<u8>,
    /// Per pixel bits, [`ArtifactKind::mask_bit`]: a bit is set exactly where its kind changed
    /// the pixel (noise and compression: everywhere they act).
    pub mask: Vec<u16>,
    /// Kinds active this frame, in [`ArtifactKind::ALL`] order: every kind of `active`, red-out
    /// under wall contact, motion blur where the blurred frame differs from the sharp one.
    pub kinds: Vec<ArtifactKind>,
    /// [`is_degraded`] of the mask and blur length with the default thresholds.
    pub degraded: bool,
}

/// Draws `active` (from [`super::ArtifactSchedule::active_at`]) onto the clean frame, with the
/// default degraded thresholds. See the module docs for the order of the stages.
pub fn apply(input: &ArtifactInput, active: &[ActiveArtifact]) -> Degraded {
    apply_with_thresholds(input, active, &DegradedThresholds::default())
}

/// [`apply`] with explicit degraded thresholds.
pub fn apply_with_thresholds(
    input: &ArtifactInput,
    active: &[ActiveArtifact],
    thresholds: &DegradedThresholds,
) -> Degraded {
    let w = input.clean.width as usize;
    let h = input.clean.height as usize;
    let n = w * h;
    // The clean colour, zero-filled if the frame's RGB channel is short (never panic on input).
    let clean: Vec<u8> = {
        let flat = input.clean.rgb.as_flattened();
        let mut v = vec![0u8; n * 3];
        let k = flat.len().min(n * 3);
        v[..k].copy_from_slice(&flat[..k]);
        v
    };
    let mut canvas = Canvas {
        w,
        h,
        rgb: clean.clone(),
        mask: vec![0; n],
    };
    let mut kinds: BTreeSet<ArtifactKind> = active.iter().map(|a| a.kind).collect();
    let ctx = Context::new(input, w, h);

    // Motion blur: the accumulated sub-frames replace the sharp frame.
    if let Some(blurred) = input.blurred_rgb {
        let bit = ArtifactKind::MotionBlur.mask_bit();
        let mut any = false;
        for (p, m) in canvas.mask.iter_mut().enumerate() {
            let b = [0, 1, 2].map(|c| blurred.get(3 * p + c).copied().unwrap_or(0));
            if b[..] != clean[3 * p..3 * p + 3] {
                *m |= bit;
                canvas.rgb[3 * p..3 * p + 3].copy_from_slice(&b);
                any = true;
            }
        }
        if any {
            kinds.insert(ArtifactKind::MotionBlur);
        }
    }

    let of = |kind: ArtifactKind| active.iter().filter(move |a| a.kind == kind);
    // On the wall: highlights, bubbles on the mucosa, then the optics (defocus, contact).
    for a in of(ArtifactKind::Specular) {
        canvas.stage(ArtifactKind::Specular, a.region, false, |img| {
            specular(&ctx, a, img)
        });
    }
    for a in of(ArtifactKind::Bubbles) {
        let bubbles = wall_bubbles(&ctx, a);
        canvas.stage(ArtifactKind::Bubbles, a.region, false, |img| {
            draw_bubbles(&ctx, &bubbles, img)
        });
    }
    for a in of(ArtifactKind::Defocus) {
        canvas.stage(ArtifactKind::Defocus, a.region, false, |img| {
            defocus(&ctx, a.intensity, img)
        });
    }
    if input.wall_contact {
        kinds.insert(ArtifactKind::RedOut);
        canvas.stage(ArtifactKind::RedOut, None, false, |img| {
            red_out(&ctx, 1.0, img)
        });
    }
    for a in of(ArtifactKind::RedOut) {
        canvas.stage(ArtifactKind::RedOut, a.region, false, |img| {
            red_out(&ctx, a.intensity, img)
        });
    }
    // On the lens.
    for a in of(ArtifactKind::Bubbles) {
        let bubbles = lens_bubbles(&ctx, a);
        canvas.stage(ArtifactKind::Bubbles, a.region, false, |img| {
            draw_bubbles(&ctx, &bubbles, img)
        });
    }
    for a in of(ArtifactKind::Mucus) {
        let film = mucus_film(&ctx, a);
        canvas.stage(ArtifactKind::Mucus, a.region, false, |img| {
            draw_mucus(&ctx, &film, img)
        });
    }
    // On the sensor and in the video encoder.
    for a in of(ArtifactKind::Overexposure) {
        canvas.stage(ArtifactKind::Overexposure, a.region, false, |img| {
            exposure(&ctx, img, |m| over_exposure_factor(a.intensity, m))
        });
    }
    for a in of(ArtifactKind::Underexposure) {
        canvas.stage(ArtifactKind::Underexposure, a.region, false, |img| {
            exposure(&ctx, img, |m| under_exposure_factor(a.intensity, m))
        });
    }
    for a in of(ArtifactKind::Noise) {
        canvas.stage(ArtifactKind::Noise, a.region, true, |img| {
            sensor_noise(&ctx, a, img)
        });
    }
    for a in of(ArtifactKind::Compression) {
        canvas.stage(ArtifactKind::Compression, None, true, |img| {
            compress(&ctx, a.intensity, img)
        });
    }

    let degraded = is_degraded(&canvas.mask, input.blur_px, thresholds);
    Degraded {
        rgb: canvas.rgb,
        mask: canvas.mask,
        kinds: kinds.into_iter().collect(),
        degraded,
    }
}

/// The image being degraded and its mask.
struct Canvas {
    w: usize,
    h: usize,
    rgb: Vec<u8>,
    mask: Vec<u16>,
}

/// An event's region in pixels: pixel `(u, v)` (centre at `(u, v)`, area `±0.5`) is inside when
/// `u0·W ≤ u + 0.5 < u1·W` and likewise for v.
#[derive(Clone, Copy, Debug)]
struct RegionPx {
    u0: f32,
    v0: f32,
    u1: f32,
    v1: f32,
}

impl RegionPx {
    fn new(region: Option<[f32; 4]>, w: usize, h: usize) -> RegionPx {
        let [a, b, c, d] = region.unwrap_or([0.0, 0.0, 1.0, 1.0]);
        let (wf, hf) = (w as f32, h as f32);
        RegionPx {
            u0: a * wf,
            v0: b * hf,
            u1: if c >= 1.0 { f32::INFINITY } else { c * wf },
            v1: if d >= 1.0 { f32::INFINITY } else { d * hf },
        }
    }

    fn contains(&self, u: usize, v: usize) -> bool {
        let x = u as f32 + 0.5;
        let y = v as f32 + 0.5;
        x >= self.u0 && x < self.u1 && y >= self.v0 && y < self.v1
    }

    /// A uniform point of the region (pixel coordinates, clamped to the image).
    fn sample(&self, rng: &mut impl Rng, w: usize, h: usize) -> Vec2 {
        let u1 = self.u1.min(w as f32);
        let v1 = self.v1.min(h as f32);
        Vec2::new(
            self.u0 + rng.random::<f32>() * (u1 - self.u0) - 0.5,
            self.v0 + rng.random::<f32>() * (v1 - self.v0) - 0.5,
        )
    }
}

impl Canvas {
    /// Runs one stage on the whole image, keeps its result inside `region` and sets `kind`'s bit
    /// where it changed a pixel (or everywhere inside `region` when `mark_all`).
    fn stage(
        &mut self,
        kind: ArtifactKind,
        region: Option<[f32; 4]>,
        mark_all: bool,
        f: impl FnOnce(&[u8]) -> Vec<u8>,
    ) {
        let new = f(&self.rgb);
        let bit = kind.mask_bit();
        let rect = RegionPx::new(region, self.w, self.h);
        let w = self.w;
        if new.len() != self.rgb.len() || w == 0 {
            return;
        }
        self.rgb
            .par_chunks_mut(3 * w)
            .zip(self.mask.par_chunks_mut(w))
            .zip(new.par_chunks(3 * w))
            .enumerate()
            .for_each(|(v, ((row, mrow), nrow))| {
                for (u, m) in mrow.iter_mut().enumerate() {
                    if !rect.contains(u, v) {
                        continue;
                    }
                    let px = &mut row[3 * u..3 * u + 3];
                    let npx = &nrow[3 * u..3 * u + 3];
                    let changed = px != npx;
                    if changed {
                        px.copy_from_slice(npx);
                    }
                    if changed || mark_all {
                        *m |= bit;
                    }
                }
            });
        debug_assert!(self.h * w == self.mask.len());
    }
}

/// Per-frame data shared by the stages.
struct Context<'a> {
    input: &'a ArtifactInput<'a>,
    w: usize,
    h: usize,
    /// The smaller image side, pixels: artifact sizes scale with it.
    size: f32,
    /// Per-pixel camera rays, built on first use (specular needs the view direction).
    rays: std::sync::OnceLock<RayTable>,
}

impl<'a> Context<'a> {
    fn new(input: &'a ArtifactInput<'a>, w: usize, h: usize) -> Self {
        Context {
            input,
            w,
            h,
            size: w.min(h) as f32,
            rays: std::sync::OnceLock::new(),
        }
    }

    fn depth(&self, p: usize) -> f32 {
        self.input
            .clean
            .depth_mm
            .get(p)
            .copied()
            .filter(|d| d.is_finite() && *d > 0.0)
            .unwrap_or(0.0)
    }

    fn normal(&self, p: usize) -> Vec3 {
        self.input
            .clean
            .normals_camera
            .get(p)
            .map_or(Vec3::ZERO, |n| Vec3::from_array(*n))
    }

    fn rays(&self) -> &RayTable {
        self.rays.get_or_init(|| {
            if self.input.camera.width as usize == self.w
                && self.input.camera.height as usize == self.h
            {
                cached_rays(self.input.camera)
            } else {
                RayTable {
                    width: self.w as u32,
                    height: self.h as u32,
                    dirs_camera: vec![Vec3::ZERO; self.w * self.h],
                }
            }
        })
    }

    /// The per-occurrence random stream of one kind.
    fn stream(&self, label: &str, occurrence: u32) -> seed::Stream {
        seed::stream(self.input.seed, label, u64::from(occurrence))
    }
}

/// The ray table of the last camera seen: unprojecting every pixel costs more than all the
/// artifacts together, and a flight keeps one camera. The table is a pure function of the
/// camera, so the cache cannot change results.
fn cached_rays(camera: &Camera) -> RayTable {
    static CACHE: Mutex<Option<(Camera, RayTable)>> = Mutex::new(None);
    if let Ok(guard) = CACHE.lock()
        && let Some((c, rays)) = guard.as_ref()
        && c == camera
    {
        return rays.clone();
    }
    let rays = RayTable::new(camera);
    if let Ok(mut guard) = CACHE.lock() {
        *guard = Some((camera.clone(), rays.clone()));
    }
    rays
}

/// An image in linear light for sampling.
struct Linear {
    w: usize,
    h: usize,
    px: Vec<[f32; 3]>,
}

impl Linear {
    fn new(img: &[u8], w: usize, h: usize) -> Linear {
        let lut = srgb_to_linear_lut();
        Linear {
            w,
            h,
            px: img
                .chunks_exact(3)
                .map(|c| [lut[c[0] as usize], lut[c[1] as usize], lut[c[2] as usize]])
                .collect(),
        }
    }

    fn at(&self, u: usize, v: usize) -> [f32; 3] {
        self.px[v * self.w + u]
    }

    /// Bilinear sample at pixel coordinates, clamped to the image.
    fn sample(&self, x: f32, y: f32) -> [f32; 3] {
        let x = x.clamp(0.0, (self.w - 1) as f32);
        let y = y.clamp(0.0, (self.h - 1) as f32);
        let x0 = x.floor() as usize;
        let y0 = y.floor() as usize;
        let x1 = (x0 + 1).min(self.w - 1);
        let y1 = (y0 + 1).min(self.h - 1);
        let fx = x - x0 as f32;
        let fy = y - y0 as f32;
        let (a, b, c, d) = (
            self.at(x0, y0),
            self.at(x1, y0),
            self.at(x0, y1),
            self.at(x1, y1),
        );
        [0, 1, 2].map(|k| {
            let top = a[k] + (b[k] - a[k]) * fx;
            let bottom = c[k] + (d[k] - c[k]) * fx;
            top + (bottom - top) * fy
        })
    }
}

fn encode3(c: [f32; 3]) -> [u8; 3] {
    c.map(encode)
}

fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * t)
}

/// Runs `f(u, v, pixel index)` for every pixel in parallel over rows; `None` keeps the input
/// pixel's bytes, so untouched pixels stay bit-identical.
fn per_pixel(
    img: &[u8],
    w: usize,
    f: impl Fn(usize, usize, usize) -> Option<[f32; 3]> + Sync,
) -> Vec<u8> {
    let mut out = img.to_vec();
    if w == 0 {
        return out;
    }
    out.par_chunks_mut(3 * w).enumerate().for_each(|(v, row)| {
        for u in 0..row.len() / 3 {
            if let Some(c) = f(u, v, v * w + u) {
                row[3 * u..3 * u + 3].copy_from_slice(&encode3(c));
            }
        }
    });
    out
}

// ---------------------------------------------------------------------------------------------
// Specular saturation

/// Wet-wall highlights that clip to white where the wall faces the tip (light and lens are
/// together, so the mirror direction is the view direction), in patches of wet mucus.
fn specular(ctx: &Context, a: &ActiveArtifact, img: &[u8]) -> Vec<u8> {
    let mut rng = ctx.stream("artifacts.specular", a.occurrence);
    let perlin = Perlin::new(rng.random());
    let patch_px = f64::from(ctx.size) * (0.015 + 0.02 * rng.random::<f64>());
    let cos_min = specular_cos_min(a.intensity);
    let lin = Linear::new(img, ctx.w, ctx.h);
    let rays = ctx.rays();
    per_pixel(img, ctx.w, |u, v, p| {
        let facing = specular_facing(ctx.normal(p), rays.dirs_camera[p], ctx.depth(p))?;
        if facing <= cos_min {
            return None;
        }
        let lobe = smoothstep(cos_min, 1.0, facing);
        let wet = 0.5 + 0.5 * perlin.get([u as f64 / patch_px, v as f64 / patch_px]) as f32;
        let patch = smoothstep(0.3, 0.6, wet);
        let hl = 4.0 * lobe * patch;
        if hl <= 0.0 {
            return None;
        }
        Some(lin.at(u, v).map(|c| c + hl))
    })
}

/// The cosine between wall normal and view direction above which a Specular event of
/// `intensity` may draw a highlight: 0.995 at intensity 0 down to 0.9 at 1.
pub(crate) fn specular_cos_min(intensity: f32) -> f32 {
    0.995 - 0.095 * intensity.clamp(0.0, 1.0)
}

/// The cosine between the lumen-facing normal and the direction back to the camera, `None`
/// where the pixel sees no wall.
pub(crate) fn specular_facing(normal: Vec3, ray: Vec3, depth_mm: f32) -> Option<f32> {
    (depth_mm > 0.0 && ray.z > 0.0 && normal != Vec3::ZERO).then(|| normal.dot(-ray))
}

// ---------------------------------------------------------------------------------------------
// Bubbles

/// One bubble as drawn: a disc in the image.
#[derive(Clone, Copy, Debug)]
struct Bubble {
    centre: Vec2,
    radius_px: f32,
    /// Sampling scale at the centre (< 1 magnifies, like a ball lens).
    magnification: f32,
    /// Brightness of the specular rim.
    rim: f32,
}

/// Bubbles on the wall: anchored to image points drawn once per occurrence, with a physical
/// radius so that they shrink with depth (`radius_px = fx · radius_mm / depth`).
fn wall_bubbles(ctx: &Context, a: &ActiveArtifact) -> Vec<Bubble> {
    let mut rng = ctx.stream("artifacts.bubbles.wall", a.occurrence);
    let rect = RegionPx::new(a.region, ctx.w, ctx.h);
    let count = 2 + (10.0 * a.intensity).round() as usize;
    let fx = ctx.input.camera.fx as f32;
    (0..count)
        .filter_map(|_| {
            let centre = rect.sample(&mut rng, ctx.w, ctx.h);
            let radius_mm = (0.15 + 0.45 * rng.random::<f32>()) * (0.6 + 0.8 * a.intensity);
            let (u, v) = (centre.x.round() as usize, centre.y.round() as usize);
            let d = ctx.depth(v.min(ctx.h - 1) * ctx.w + u.min(ctx.w - 1));
            if d <= 0.0 {
                return None;
            }
            Some(Bubble {
                centre,
                radius_px: (fx * radius_mm / d).clamp(1.5, 0.2 * ctx.size),
                magnification: 0.7,
                rim: 0.5,
            })
        })
        .collect()
}

/// Bubbles in the fluid on the lens: large discs that drift slowly through the occurrence.
fn lens_bubbles(ctx: &Context, a: &ActiveArtifact) -> Vec<Bubble> {
    let mut rng = ctx.stream("artifacts.bubbles.lens", a.occurrence);
    let rect = RegionPx::new(a.region, ctx.w, ctx.h);
    let count = 1 + (3.0 * a.intensity).round() as usize;
    (0..count)
        .map(|_| {
            let start = rect.sample(&mut rng, ctx.w, ctx.h);
            let drift =
                Vec2::new(rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5) * (0.1 * ctx.size);
            let radius_px =
                ctx.size * (0.02 + 0.06 * rng.random::<f32>()) * (0.6 + 0.8 * a.intensity);
            Bubble {
                centre: start + drift * a.phase,
                radius_px,
                magnification: 0.55,
                rim: 0.7,
            }
        })
        .collect()
}

/// Draws bubbles: inside each disc the image is sampled at a lens-like displaced position
/// (refraction), dimmed towards the edge (total reflection), with a bright rim and a specular
/// dot towards the light.
fn draw_bubbles(ctx: &Context, bubbles: &[Bubble], img: &[u8]) -> Vec<u8> {
    if bubbles.is_empty() {
        return img.to_vec();
    }
    let lin = Linear::new(img, ctx.w, ctx.h);
    per_pixel(img, ctx.w, |u, v, _| {
        let p = Vec2::new(u as f32, v as f32);
        let mut colour: Option<[f32; 3]> = None;
        for b in bubbles {
            let d = p - b.centre;
            let r = b.radius_px;
            if d.x.abs() >= r + 0.5 || d.y.abs() >= r + 0.5 {
                continue;
            }
            let rho = d.length() / r;
            // Anti-aliased edge: coverage over the last pixel.
            let alpha = ((1.0 - rho) * r + 0.5).clamp(0.0, 1.0);
            if alpha <= 0.0 {
                continue;
            }
            let rho = rho.min(1.0);
            let scale = b.magnification + (1.0 - b.magnification) * rho * rho;
            let q = b.centre + d * scale;
            let seen = lin.sample(q.x, q.y);
            let transmit = 0.7 + 0.3 * (1.0 - rho * rho).max(0.0).sqrt();
            let rim = b.rim * (-((rho - 0.93) / 0.04).powi(2)).exp();
            let hl_at = b.centre + Vec2::new(-0.35, -0.4) * r;
            let hl = 2.5 * (-((p - hl_at).length_squared()) / (0.02 * r * r + 0.5)).exp();
            let inside = seen.map(|c| c * transmit + rim + hl);
            let under = colour.unwrap_or_else(|| lin.at(u, v));
            colour = Some(lerp3(under, inside, alpha));
        }
        colour
    })
}

// ---------------------------------------------------------------------------------------------
// Mucus

/// A translucent blob of mucus on the lens, with a noise-shaped outline and a smear.
struct Blob {
    centre: Vec2,
    radius_px: f32,
    perlin: Perlin,
    opacity: f32,
    smear_dir: Vec2,
    smear_px: f32,
}

/// A string of mucus: a sagging thread between two points.
struct Strand {
    points: Vec<Vec2>,
    width_px: f32,
    opacity: f32,
}

struct Film {
    blobs: Vec<Blob>,
    strands: Vec<Strand>,
}

/// The blobs and strings of one occurrence, drawn once from its stream; they slide down the
/// lens slowly as the occurrence goes on.
fn mucus_film(ctx: &Context, a: &ActiveArtifact) -> Film {
    let mut rng = ctx.stream("artifacts.mucus", a.occurrence);
    let rect = RegionPx::new(a.region, ctx.w, ctx.h);
    let s = a.intensity;
    let slide = Vec2::new(0.0, 0.08 * ctx.size * a.phase);
    let blobs = (0..1 + (3.0 * s).round() as usize)
        .map(|_| {
            let centre = rect.sample(&mut rng, ctx.w, ctx.h) + slide;
            let angle = std::f32::consts::TAU * rng.random::<f32>();
            let radius_px = ctx.size * (0.08 + 0.14 * rng.random::<f32>()) * (0.6 + 0.8 * s);
            Blob {
                centre,
                radius_px,
                perlin: Perlin::new(rng.random()),
                opacity: 0.6 + 0.35 * s,
                smear_dir: Vec2::new(angle.cos(), angle.sin()),
                smear_px: radius_px * (0.15 + 0.3 * rng.random::<f32>()),
            }
        })
        .collect();
    let strands = (0..(2.0 * s).round() as usize)
        .map(|_| {
            let a0 = rect.sample(&mut rng, ctx.w, ctx.h) + slide;
            let angle = std::f32::consts::TAU * rng.random::<f32>();
            let len = ctx.size * (0.2 + 0.4 * rng.random::<f32>());
            let a1 = a0 + Vec2::new(angle.cos(), angle.sin()) * len;
            let sag = Vec2::new(0.0, len * (0.1 + 0.2 * rng.random::<f32>()));
            let mid = (a0 + a1) * 0.5 + sag;
            let points = (0..=16)
                .map(|i| {
                    let t = i as f32 / 16.0;
                    a0 * ((1.0 - t) * (1.0 - t)) + mid * (2.0 * t * (1.0 - t)) + a1 * (t * t)
                })
                .collect();
            Strand {
                points,
                width_px: 1.5 + 2.5 * rng.random::<f32>(),
                opacity: 0.5 + 0.3 * s,
            }
        })
        .collect();
    Film { blobs, strands }
}

/// Mucus colour in linear light: pale yellow-white, lit by the tip.
const MUCUS_RGB: [f32; 3] = [0.62, 0.58, 0.40];
/// How the film tints what shows through it.
const MUCUS_TINT: [f32; 3] = [1.0, 0.97, 0.82];

fn draw_mucus(ctx: &Context, film: &Film, img: &[u8]) -> Vec<u8> {
    if film.blobs.is_empty() && film.strands.is_empty() {
        return img.to_vec();
    }
    let lin = Linear::new(img, ctx.w, ctx.h);
    per_pixel(img, ctx.w, |u, v, _| {
        let p = Vec2::new(u as f32, v as f32);
        let mut colour: Option<[f32; 3]> = None;
        for b in &film.blobs {
            let d = p - b.centre;
            let reach = 1.4 * b.radius_px;
            if d.x.abs() >= reach || d.y.abs() >= reach {
                continue;
            }
            // A lumpy outline: two octaves of noise at the blob's scale.
            let at = |scale: f32| {
                b.perlin.get([
                    f64::from(p.x / (scale * b.radius_px)),
                    f64::from(p.y / (scale * b.radius_px)),
                ]) as f32
            };
            let wobble = 0.7 * at(0.9) + 0.3 * at(0.3);
            let edge = 1.0 - d.length() / b.radius_px + 0.3 * wobble;
            let alpha = b.opacity * smoothstep(0.0, 0.5, edge);
            if alpha <= 0.0 {
                continue;
            }
            // Smear: a directional blur of what lies behind the film.
            let mut smear = [0.0f32; 3];
            for k in 0..9 {
                let q = p + b.smear_dir * (b.smear_px * (k as f32 / 8.0 - 0.5));
                let c = lin.sample(q.x, q.y);
                for (s, x) in smear.iter_mut().zip(c) {
                    *s += x / 9.0;
                }
            }
            // A thin film: mostly the smeared view, brightened by the light it scatters and
            // tinted yellow.
            let film_rgb = [0, 1, 2].map(|k| 1.05 * smear[k] * MUCUS_TINT[k] + 0.12 * MUCUS_RGB[k]);
            let under = colour.unwrap_or_else(|| lin.at(u, v));
            // The smear shows through the whole film; the film's own colour follows alpha.
            colour = Some(lerp3(under, film_rgb, alpha.min(1.0)));
        }
        for s in &film.strands {
            let dist = s
                .points
                .windows(2)
                .map(|seg| distance_to_segment(p, seg[0], seg[1]))
                .fold(f32::INFINITY, f32::min);
            if dist >= s.width_px {
                continue;
            }
            let alpha = s.opacity * (1.0 - smoothstep(0.5 * s.width_px, s.width_px, dist));
            if alpha <= 0.0 {
                continue;
            }
            let under = colour.unwrap_or_else(|| lin.at(u, v));
            let strand_rgb = MUCUS_RGB.map(|c| c * 1.3);
            colour = Some(lerp3(under, strand_rgb, alpha));
        }
        colour
    })
}

fn distance_to_segment(p: Vec2, a: Vec2, b: Vec2) -> f32 {
    let ab = b - a;
    let len2 = ab.length_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).length()
}

// ---------------------------------------------------------------------------------------------
// Defocus

/// Circle of confusion radius, pixels, of a wall at `depth_mm` under a Defocus event of
/// `intensity` in an image whose smaller side is `size_px`: thin-lens-like growth
/// `0.1 · size_px · intensity · (FOCUS_NEAR_MM / depth − 1)` below the near focus limit, up to
/// 6 % of the image (a wall at 1.5 mm and intensity 1: 10 % of the image side, capped at 6 %).
pub fn defocus_radius_px(depth_mm: f32, intensity: f32, size_px: f32) -> f32 {
    if !(depth_mm > 0.0 && depth_mm < FOCUS_NEAR_MM) {
        return 0.0;
    }
    let k = 0.1 * size_px * intensity.clamp(0.0, 1.0);
    (k * (FOCUS_NEAR_MM / depth_mm - 1.0)).min(0.06 * size_px)
}

/// A disc (gather) blur whose radius follows each pixel's depth; pixels whose circle of
/// confusion is at most one pixel stay sharp.
fn defocus(ctx: &Context, intensity: f32, img: &[u8]) -> Vec<u8> {
    const TAPS: usize = 32;
    const GOLDEN_RAD: f32 = 2.399_963;
    let lin = Linear::new(img, ctx.w, ctx.h);
    let pattern: Vec<Vec2> = (0..TAPS)
        .map(|i| {
            let r = ((i as f32 + 0.5) / TAPS as f32).sqrt();
            let a = GOLDEN_RAD * i as f32;
            Vec2::new(a.cos(), a.sin()) * r
        })
        .collect();
    per_pixel(img, ctx.w, |u, v, p| {
        let c = defocus_radius_px(ctx.depth(p), intensity, ctx.size);
        if c <= 1.0 {
            return None;
        }
        let mut sum = [0.0f32; 3];
        for t in &pattern {
            let s = lin.sample(u as f32 + t.x * c, v as f32 + t.y * c);
            for (a, x) in sum.iter_mut().zip(s) {
                *a += x;
            }
        }
        Some(sum.map(|x| x / TAPS as f32))
    })
}

// ---------------------------------------------------------------------------------------------
// Red-out

/// Light through the mucosa against the lens: a heavily blurred, saturated red-orange view.
fn red_out(ctx: &Context, intensity: f32, img: &[u8]) -> Vec<u8> {
    let lin = Linear::new(img, ctx.w, ctx.h);
    let radius = (0.06 * ctx.size).round().max(1.0) as usize;
    let blurred = box_blur(&box_blur(&lin, radius), radius);
    let s = intensity.clamp(0.0, 1.0);
    per_pixel(img, ctx.w, |u, v, p| {
        let b = blurred.px[p];
        let y = 0.2126 * b[0] + 0.7152 * b[1] + 0.0722 * b[2];
        let glow = 0.25 + 0.75 * y;
        let red = [0.85 * glow, 0.05 * glow, 0.012 * glow];
        Some(lerp3(lin.at(u, v), red, s))
    })
}

/// Separable box blur of radius `r`, clamped at the edges.
fn box_blur(img: &Linear, r: usize) -> Linear {
    let (w, h) = (img.w, img.h);
    let pass = |src: &[[f32; 3]], horizontal: bool| -> Vec<[f32; 3]> {
        let (outer, inner) = if horizontal { (h, w) } else { (w, h) };
        let lines: Vec<Vec<[f32; 3]>> = (0..outer)
            .into_par_iter()
            .map(|o| {
                let at = |i: usize| {
                    if horizontal {
                        src[o * w + i]
                    } else {
                        src[i * w + o]
                    }
                };
                // A sliding window: add the pixel entering, drop the one leaving, so the cost
                // does not grow with the radius. The running sum is f64 so that it does not
                // drift over a line.
                let mut sum = [0.0f64; 3];
                for j in 0..r.min(inner) {
                    for (s, x) in sum.iter_mut().zip(at(j)) {
                        *s += f64::from(x);
                    }
                }
                (0..inner)
                    .map(|i| {
                        if i + r < inner {
                            for (s, x) in sum.iter_mut().zip(at(i + r)) {
                                *s += f64::from(x);
                            }
                        }
                        if i > r {
                            for (s, x) in sum.iter_mut().zip(at(i - r - 1)) {
                                *s -= f64::from(x);
                            }
                        }
                        let lo = i.saturating_sub(r);
                        let hi = (i + r).min(inner - 1);
                        let k = (hi - lo + 1) as f64;
                        sum.map(|x| (x / k) as f32)
                    })
                    .collect()
            })
            .collect();
        let mut out = vec![[0.0; 3]; w * h];
        for (o, line) in lines.into_iter().enumerate() {
            for (i, c) in line.into_iter().enumerate() {
                let idx = if horizontal { o * w + i } else { i * w + o };
                out[idx] = c;
            }
        }
        out
    };
    let horizontal = pass(&img.px, true);
    Linear {
        w,
        h,
        px: pass(&horizontal, false),
    }
}

// ---------------------------------------------------------------------------------------------
// Exposure

/// The brightest channel above which overexposure starts to blow a pixel out, after the gain.
const OVER_KNEE: f32 = 0.6;
/// The brightest channel below which underexposure starts to crush a pixel, after the gain.
const UNDER_KNEE: f32 = 0.05;

/// How far an overexposure of `intensity` pushes a pixel whose brightest linear channel is
/// `max_lin` towards white: 0 (untouched) while `max_lin · gain` stays under the knee, 1
/// (clipped) from `max_lin · gain = 1`; the gain is `1 + 7·intensity`.
fn over_exposure_factor(intensity: f32, max_lin: f32) -> ExposureStep {
    let gain = 1.0 + 7.0 * intensity.clamp(0.0, 1.0);
    let k = smoothstep(OVER_KNEE, 1.0, max_lin * gain);
    if k <= 0.0 {
        ExposureStep::Keep
    } else {
        ExposureStep::TowardWhite(k)
    }
}

/// How much an underexposure of `intensity` keeps of a pixel whose brightest linear channel is
/// `max_lin`: all of it while `max_lin · gain` is above the knee, falling smoothly to nothing at
/// black; the gain is `1 / (1 + 19·intensity)`.
fn under_exposure_factor(intensity: f32, max_lin: f32) -> ExposureStep {
    let gain = 1.0 / (1.0 + 19.0 * intensity.clamp(0.0, 1.0));
    let keep = smoothstep(0.0, UNDER_KNEE, max_lin * gain);
    if keep >= 1.0 {
        ExposureStep::Keep
    } else {
        ExposureStep::Scale(keep)
    }
}

/// What an exposure curve does to one pixel.
enum ExposureStep {
    Keep,
    TowardWhite(f32),
    Scale(f32),
}

fn exposure(ctx: &Context, img: &[u8], curve: impl Fn(f32) -> ExposureStep + Sync) -> Vec<u8> {
    let lin = Linear::new(img, ctx.w, ctx.h);
    per_pixel(img, ctx.w, |u, v, _| {
        let c = lin.at(u, v);
        match curve(c[0].max(c[1]).max(c[2])) {
            ExposureStep::Keep => None,
            ExposureStep::TowardWhite(k) => Some(lerp3(c, [1.0; 3], k)),
            ExposureStep::Scale(k) => Some(c.map(|x| x * k)),
        }
    })
}

/// The linear brightness from which an overexposure of `intensity` changes pixels (for tests).
#[cfg(test)]
pub(crate) fn over_exposure_onset(intensity: f32) -> f32 {
    OVER_KNEE / (1.0 + 7.0 * intensity.clamp(0.0, 1.0))
}

/// The linear brightness below which an underexposure of `intensity` changes pixels.
#[cfg(test)]
pub(crate) fn under_exposure_onset(intensity: f32) -> f32 {
    UNDER_KNEE * (1.0 + 19.0 * intensity.clamp(0.0, 1.0))
}

// ---------------------------------------------------------------------------------------------
// Sensor noise

/// Gaussian read noise plus signal-dependent shot noise in linear light, per frame and row from
/// `(seed, frame_index, occurrence, row)`, so rows can run on any thread.
fn sensor_noise(ctx: &Context, a: &ActiveArtifact, img: &[u8]) -> Vec<u8> {
    let s = a.intensity.clamp(0.0, 1.0);
    let read = 0.001 + 0.006 * s;
    let shot = 0.004 * s;
    let frame_key = seed::stable_hash(
        seed::stable_hash(
            ctx.input.seed,
            "artifacts.noise.frame",
            ctx.input.frame_index,
        ),
        "artifacts.noise.occurrence",
        u64::from(a.occurrence),
    );
    let lut = srgb_to_linear_lut();
    let w = ctx.w;
    let mut out = img.to_vec();
    if w == 0 {
        return out;
    }
    out.par_chunks_mut(3 * w).enumerate().for_each(|(v, row)| {
        let mut rng = seed::stream(frame_key, "artifacts.noise.row", v as u64);
        for b in row.iter_mut() {
            let x = lut[*b as usize];
            let z: f32 = rng.sample(StandardNormal);
            let sigma = (read * read + shot * x).sqrt();
            *b = encode(x + sigma * z);
        }
    });
    out
}

// ---------------------------------------------------------------------------------------------
// Compression

/// JPEG's luminance quantisation table (ITU T.81 Annex K), row-major.
const Q_LUMA: [u8; 64] = [
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56,
    14, 17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113,
    92, 49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99,
];
/// JPEG's chrominance quantisation table.
const Q_CHROMA: [u8; 64] = [
    17, 18, 24, 47, 99, 99, 99, 99, 18, 21, 26, 66, 99, 99, 99, 99, 24, 26, 56, 99, 99, 99, 99, 99,
    47, 66, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
];

/// The JPEG quality a Compression event of `intensity` stands for: 95 at 0 down to 10 at 1.
pub fn jpeg_quality(intensity: f32) -> u32 {
    (95.0 - 85.0 * intensity.clamp(0.0, 1.0)).round() as u32
}

/// libjpeg's scaling of the base tables to a quality.
fn scaled_table(base: &[u8; 64], quality: u32) -> [f32; 64] {
    let q = quality.clamp(1, 100);
    let scale = if q < 50 { 5000 / q } else { 200 - 2 * q };
    base.map(|b| ((u32::from(b) * scale + 50) / 100).clamp(1, 255) as f32)
}

/// 8×8 block DCT quantisation of Y′CbCr (4:4:4), as a baseline JPEG encoder and decoder do,
/// with edge blocks padded by repeating the last row and column.
fn compress(ctx: &Context, intensity: f32, img: &[u8]) -> Vec<u8> {
    let (w, h) = (ctx.w, ctx.h);
    let quality = jpeg_quality(intensity);
    let tables = [
        scaled_table(&Q_LUMA, quality),
        scaled_table(&Q_CHROMA, quality),
        scaled_table(&Q_CHROMA, quality),
    ];
    // cos[x][k] = c(k)/2 · cos((2x+1)kπ/16).
    let mut cos = [[0.0f32; 8]; 8];
    for (x, row) in cos.iter_mut().enumerate() {
        for (k, c) in row.iter_mut().enumerate() {
            let ck = if k == 0 {
                std::f32::consts::FRAC_1_SQRT_2
            } else {
                1.0
            };
            *c = 0.5 * ck * ((2 * x + 1) as f32 * k as f32 * std::f32::consts::PI / 16.0).cos();
        }
    }
    let mut out = img.to_vec();
    if w == 0 {
        return out;
    }
    out.par_chunks_mut(3 * w * 8)
        .enumerate()
        .for_each(|(by, band)| {
            let rows = band.len() / (3 * w);
            for bx in 0..w.div_ceil(8) {
                // Y′CbCr of the block, level-shifted.
                let mut planes = [[0.0f32; 64]; 3];
                for y in 0..8 {
                    let v = (by * 8 + y).min(h - 1);
                    for x in 0..8 {
                        let u = (bx * 8 + x).min(w - 1);
                        let i = 3 * (v * w + u);
                        let (r, g, b) = (
                            f32::from(img[i]),
                            f32::from(img[i + 1]),
                            f32::from(img[i + 2]),
                        );
                        planes[0][y * 8 + x] = 0.299 * r + 0.587 * g + 0.114 * b - 128.0;
                        planes[1][y * 8 + x] = -0.168_736 * r - 0.331_264 * g + 0.5 * b;
                        planes[2][y * 8 + x] = 0.5 * r - 0.418_688 * g - 0.081_312 * b;
                    }
                }
                for (plane, table) in planes.iter_mut().zip(&tables) {
                    let coef = dct8x8(plane, &cos, false);
                    let quant: [f32; 64] =
                        std::array::from_fn(|i| (coef[i] / table[i]).round() * table[i]);
                    *plane = dct8x8(&quant, &cos, true);
                }
                for y in 0..rows.min(8) {
                    for x in 0..8 {
                        let u = bx * 8 + x;
                        if u >= w {
                            break;
                        }
                        let yy = planes[0][y * 8 + x] + 128.0;
                        let cb = planes[1][y * 8 + x];
                        let cr = planes[2][y * 8 + x];
                        let rgb = [
                            yy + 1.402 * cr,
                            yy - 0.344_136 * cb - 0.714_136 * cr,
                            yy + 1.772 * cb,
                        ];
                        let i = 3 * (y * w + u);
                        for (k, c) in rgb.into_iter().enumerate() {
                            band[i + k] = (c + 0.5).clamp(0.0, 255.0) as u8;
                        }
                    }
                }
            }
        });
    out
}

/// The separable 8×8 DCT-II (`inverse = false`) or its inverse, orthonormal.
fn dct8x8(block: &[f32; 64], cos: &[[f32; 8]; 8], inverse: bool) -> [f32; 64] {
    let mut tmp = [0.0f32; 64];
    let mut out = [0.0f32; 64];
    // Rows, then columns.
    for y in 0..8 {
        for k in 0..8 {
            let mut s = 0.0;
            for x in 0..8 {
                s += if inverse {
                    block[y * 8 + x] * cos[k][x]
                } else {
                    block[y * 8 + x] * cos[x][k]
                };
            }
            tmp[y * 8 + k] = s;
        }
    }
    for x in 0..8 {
        for k in 0..8 {
            let mut s = 0.0;
            for y in 0..8 {
                s += if inverse {
                    tmp[y * 8 + x] * cos[k][y]
                } else {
                    tmp[y * 8 + x] * cos[y][k]
                };
            }
            out[k * 8 + x] = s;
        }
    }
    out
}
