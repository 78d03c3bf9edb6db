// The wgpu renderer's compute pass: one invocation per pixel and pose.
//
// It mirrors the CPU reference renderer line by line so that both give the same frames:
// - rays: the camera's RayTable (exact iterative unprojection on the CPU), uploaded once;
// - traversal: sim/src/raycast/mod.rs (`Bvh::intersect_range`): nearer child first, pop culling
//   by entry distance, far distance widened by 1 + 2γ₃, t in (t_min, t_max] with exact ties in t
//   going to the lowest source triangle index;
// - triangle test: sim/src/raycast/triangle.rs (Woop, Benthin and Wald 2013, watertight), with
//   the CPU's f64 re-evaluation of edge functions on exact zeros replaced by an fma-compensated
//   f32 difference of products (WGSL has no f64);
// - shading: sim/src/render/shading.rs and texture.rs (`MucosaTexture::sample`, bilinear with
//   wrap-around, done by hand on a storage buffer so that it matches the CPU exactly).
//
// Output: planar u32 words per pose, `pixel_count` words per plane, planes in the order
// depth (f32 bits), branch id, packed sRGB (r | g << 8 | b << 16), normals (3 f32 per pixel).

struct Params {
    width: u32,
    height: u32,
    pixel_count: u32,
    pose_count: u32,
    near_mm: f32,
    far_mm: f32,
    // Bit 0: shade RGB; bit 1: normals; bit 2: branch ids. Depth is always written.
    channels: u32,
    texture_along: u32,
    texture_around: u32,
    along_period_mm: f32,
    light_power: f32,
    specular_strength: f32,
    specular_shininess: f32,
    exposure: f32,
    vignetting: f32,
    mottle: f32,
    vessel_strength: f32,
    capillary_strength: f32,
    ring_pitch_mm: f32,
    ring_width: f32,
    mucosa_rgb: vec4<f32>,
    mucosa_dark_rgb: vec4<f32>,
    cartilage_rgb: vec4<f32>,
    vessel_rgb: vec4<f32>,
}

// `world_from_camera` as the CPU's `Mat3::from_quat` columns plus the camera centre.
struct GpuPose {
    x_axis: vec4<f32>,
    y_axis: vec4<f32>,
    z_axis: vec4<f32>,
    origin_mm: vec4<f32>,
}

// raycast::BvhNode, byte for byte.
struct BvhNode {
    min: vec3<f32>,
    left_or_first: u32,
    max: vec3<f32>,
    count: u32,
}

// raycast::BvhTriangle, byte for byte: the corners in the source triangle's winding order and
// the source triangle's index into `mesh_indices`.
struct BvhTriangle {
    v0: vec3<f32>,
    triangle: u32,
    v1: vec3<f32>,
    pad1: u32,
    v2: vec3<f32>,
    pad2: u32,
}

// One mesh vertex's shading attributes. `cartilage` is the ring strength of the vertex's
// branch (Scene::cartilage), so that the hit branch's strength is read with its id.
struct GpuVertex {
    normal: vec3<f32>,
    branch_id: u32,
    surface: vec2<f32>,
    cartilage: f32,
    pad: f32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> poses: array<GpuPose>;
@group(0) @binding(2) var<storage, read> rays: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> nodes: array<BvhNode>;
@group(0) @binding(4) var<storage, read> triangles: array<BvhTriangle>;
// TriMesh::triangles flattened: the vertex indices of source triangle k are 3k, 3k + 1, 3k + 2.
@group(0) @binding(5) var<storage, read> mesh_indices: array<u32>;
@group(0) @binding(6) var<storage, read> vertices: array<GpuVertex>;
@group(0) @binding(7) var<storage, read> texels: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> frames: array<u32>;

const NO_BRANCH: u32 = 65535u;
const NO_HIT: u32 = 0xffffffffu;
// raycast::MAX_DEPTH + 1: the build never makes a deeper tree, so the stack cannot overflow.
const STACK_SIZE: u32 = 96u;
// γ₃ = 3ε/(1 − 3ε), ε = 2⁻²⁴ (raycast::GAMMA3).
const GAMMA3: f32 = 1.7881396e-7;
const PI: f32 = 3.14159265358979323846;
const TAU: f32 = 6.28318530717958647692;

const CHANNEL_RGB: u32 = 1u;
const CHANNEL_NORMALS: u32 = 2u;
const CHANNEL_IDS: u32 = 4u;

// ---- f32 helpers with Rust's semantics --------------------------------------------------------

// Rust's f32::min / f32::max ignore a NaN operand; WGSL leaves that undefined.
fn fmin(a: f32, b: f32) -> f32 {
    return select(select(min(a, b), a, b != b), b, a != a);
}

fn fmax(a: f32, b: f32) -> f32 {
    return select(select(max(a, b), a, b != b), b, a != a);
}

// 1/x with IEEE results for ±0 (±∞), which WGSL does not promise.
fn recip(x: f32) -> f32 {
    let inf = bitcast<f32>((bitcast<u32>(x) & 0x80000000u) | 0x7f800000u);
    return select(1.0 / x, inf, x == 0.0);
}

// a·b − c·d with one rounding (Kahan's algorithm with fma): the stand-in for the CPU's f64
// re-evaluation of an edge function that rounded to exactly zero.
fn diff_of_products(a: f32, b: f32, c: f32, d: f32) -> f32 {
    let cd = c * d;
    let err = fma(-c, d, cd);
    let dop = fma(a, b, -cd);
    return dop + err;
}

// ---- ray casting ------------------------------------------------------------------------------

// The permutation and shear as three row vectors (raycast/triangle.rs): row 0 is
// e_kx − Sx·e_kz, row 1 e_ky − Sy·e_kz, row 2 Sz·e_kz, so that a corner transforms with three
// dot products and no data-dependent indexing; the zero entries add exact zeros.
struct Ray {
    origin: vec3<f32>,
    inv_dir: vec3<f32>,
    row_x: vec3<f32>,
    row_y: vec3<f32>,
    row_z: vec3<f32>,
}

fn unit_axis(k: u32) -> vec3<f32> {
    return vec3<f32>(select(0.0, 1.0, k == 0u), select(0.0, 1.0, k == 1u), select(0.0, 1.0, k == 2u));
}

fn prepare_ray(origin: vec3<f32>, dir: vec3<f32>) -> Ray {
    let a = abs(dir);
    // kz: the dimension where the direction is largest.
    var kz = 2u;
    if a.x >= a.y && a.x >= a.z {
        kz = 0u;
    } else if a.y >= a.z {
        kz = 1u;
    }
    var kx = (kz + 1u) % 3u;
    var ky = (kx + 1u) % 3u;
    // Swap to keep the winding (and so the sign of the determinant) consistent.
    if dir[kz] < 0.0 {
        let tmp = kx;
        kx = ky;
        ky = tmp;
    }
    let sx = dir[kx] / dir[kz];
    let sy = dir[ky] / dir[kz];
    let sz = 1.0 / dir[kz];
    let ez = unit_axis(kz);
    let inv_dir = vec3<f32>(recip(dir.x), recip(dir.y), recip(dir.z));
    return Ray(origin, inv_dir, unit_axis(kx) - ez * sx, unit_axis(ky) - ez * sy, ez * sz);
}

// Entry parameter of the ray into a node's box within [t_min, t_max]; negative infinity-free:
// returns a value > far (never accepted) when the ray misses.
struct Entry {
    hit: bool,
    t: f32,
}

fn enter(ray: Ray, node: BvhNode, t_min: f32, t_max: f32) -> Entry {
    let lo = (node.min - ray.origin) * ray.inv_dir;
    let hi = (node.max - ray.origin) * ray.inv_dir;
    let mn = vec3<f32>(fmin(lo.x, hi.x), fmin(lo.y, hi.y), fmin(lo.z, hi.z));
    let mx = vec3<f32>(fmax(lo.x, hi.x), fmax(lo.y, hi.y), fmax(lo.z, hi.z));
    let near = fmax(fmax(fmax(mn.x, mn.y), mn.z), t_min);
    let far = fmin(fmin(fmin(mx.x, mx.y), mx.z), t_max) * (1.0 + 2.0 * GAMMA3);
    return Entry(near <= far, near);
}

struct TriHit {
    hit: bool,
    t: f32,
    u: f32,
    v: f32,
}

// Accepts t in (t_min, t_max]: the closed upper end lets the closest-hit search break exact
// ties by triangle index.
fn intersect_triangle(ray: Ray, tri: BvhTriangle, t_min: f32, t_max: f32) -> TriHit {
    let miss = TriHit(false, 0.0, 0.0, 0.0);
    let a = tri.v0 - ray.origin;
    let b = tri.v1 - ray.origin;
    let c = tri.v2 - ray.origin;
    let ax = dot(ray.row_x, a);
    let ay = dot(ray.row_y, a);
    let bx = dot(ray.row_x, b);
    let by = dot(ray.row_y, b);
    let cx = dot(ray.row_x, c);
    let cy = dot(ray.row_y, c);
    var e_u = cx * by - cy * bx;
    var e_v = ax * cy - ay * cx;
    var e_w = bx * ay - by * ax;
    if e_u == 0.0 || e_v == 0.0 || e_w == 0.0 {
        e_u = diff_of_products(cx, by, cy, bx);
        e_v = diff_of_products(ax, cy, ay, cx);
        e_w = diff_of_products(bx, ay, by, ax);
    }
    if (e_u < 0.0 || e_v < 0.0 || e_w < 0.0) && (e_u > 0.0 || e_v > 0.0 || e_w > 0.0) {
        return miss;
    }
    let det = e_u + e_v + e_w;
    if det == 0.0 {
        return miss;
    }
    let az = dot(ray.row_z, a);
    let bz = dot(ray.row_z, b);
    let cz = dot(ray.row_z, c);
    let t_scaled = e_u * az + e_v * bz + e_w * cz;
    // Compare t·det against the range without dividing (sign-aware).
    if det > 0.0 {
        if t_scaled <= t_min * det || t_scaled > t_max * det {
            return miss;
        }
    } else if t_scaled >= t_min * det || t_scaled < t_max * det {
        return miss;
    }
    let inv_det = 1.0 / det;
    return TriHit(true, t_scaled * inv_det, e_v * inv_det, e_w * inv_det);
}

struct Hit {
    // Index into `triangles` (BVH order), NO_HIT when nothing was hit.
    slot: u32,
    // The source mesh triangle.
    triangle: u32,
    t: f32,
    u: f32,
    v: f32,
}

// The closest hit with t_min < t ≤ t_max: Bvh::intersect_range.
fn intersect_range(origin: vec3<f32>, dir: vec3<f32>, t_min: f32, t_max: f32) -> Hit {
    var best = Hit(NO_HIT, NO_HIT, t_max, 0.0, 0.0);
    let ray = prepare_ray(origin, dir);
    if !enter(ray, nodes[0], t_min, best.t).hit {
        return best;
    }
    // Entries: node index and the bits of the ray's entry parameter, to cull on pop. One array
    // of pairs and a node index (not a node copy) keep private-memory traffic low.
    var stack: array<vec2<u32>, STACK_SIZE>;
    var sp = 0u;
    var current = 0u;
    loop {
        var descended = false;
        let count = nodes[current].count;
        let lf = nodes[current].left_or_first;
        if count > 0u {
            for (var k = 0u; k < count; k++) {
                let tri = triangles[lf + k];
                let h = intersect_triangle(ray, tri, t_min, best.t);
                // Exact ties in t go to the lowest source triangle (NO_HIT is the largest).
                if h.hit && (h.t < best.t || tri.triangle < best.triangle) {
                    best = Hit(lf + k, tri.triangle, h.t, h.u, h.v);
                }
            }
        } else {
            let el = enter(ray, nodes[lf], t_min, best.t);
            let er = enter(ray, nodes[lf + 1u], t_min, best.t);
            if el.hit && er.hit {
                // Nearer child first; the other waits with its entry distance.
                if el.t <= er.t {
                    stack[sp] = vec2<u32>(lf + 1u, bitcast<u32>(er.t));
                    current = lf;
                } else {
                    stack[sp] = vec2<u32>(lf, bitcast<u32>(el.t));
                    current = lf + 1u;
                }
                sp += 1u;
                descended = true;
            } else if el.hit {
                current = lf;
                descended = true;
            } else if er.hit {
                current = lf + 1u;
                descended = true;
            }
        }
        if descended {
            continue;
        }
        // Pop the next node the ray may still reach before the best hit.
        var found = false;
        loop {
            if sp == 0u {
                break;
            }
            sp -= 1u;
            let entry = stack[sp];
            if bitcast<f32>(entry.y) <= best.t {
                current = entry.x;
                found = true;
                break;
            }
        }
        if !found {
            break;
        }
    }
    return best;
}

// ---- hit attributes (render/cpu.rs) -----------------------------------------------------------

fn hit_weights(hit: Hit) -> vec3<f32> {
    return vec3<f32>(1.0 - hit.u - hit.v, hit.u, hit.v);
}

// The hit triangle's corners: positions (BVH copy) and mesh vertex indices.
struct Corners {
    v0: vec3<f32>,
    v1: vec3<f32>,
    v2: vec3<f32>,
    i0: u32,
    i1: u32,
    i2: u32,
}

fn hit_corners(hit: Hit) -> Corners {
    let tri = triangles[hit.slot];
    let k = 3u * hit.triangle;
    return Corners(tri.v0, tri.v1, tri.v2, mesh_indices[k], mesh_indices[k + 1u], mesh_indices[k + 2u]);
}

// The mesh vertex of the corner with the largest weight (first corner on ties).
fn hit_corner(tri: Corners, w: vec3<f32>) -> u32 {
    var k = 0u;
    var best = w.x;
    if w.y > best {
        k = 1u;
        best = w.y;
    }
    if w.z > best {
        k = 2u;
    }
    return select(select(tri.i0, tri.i1, k == 1u), tri.i2, k == 2u);
}

// glam's `try_normalize`: None (here false) when the length is zero or not finite.
fn normalize_checked(v: vec3<f32>) -> vec4<f32> {
    let len = length(v);
    let rcp = 1.0 / len;
    let ok = len > 0.0 && rcp > 0.0 && rcp < 3.4028235e38;
    return vec4<f32>(v * rcp, select(0.0, 1.0, ok));
}

// The interpolated outward (into the wall) unit normal, world frame; the face normal where the
// corner normals cancel.
fn hit_normal_world(tri: Corners, w: vec3<f32>) -> vec3<f32> {
    let n = vertices[tri.i0].normal * w.x + vertices[tri.i1].normal * w.y
        + vertices[tri.i2].normal * w.z;
    let interpolated = normalize_checked(n);
    if interpolated.w > 0.0 {
        return interpolated.xyz;
    }
    let face = normalize_checked(cross(tri.v1 - tri.v0, tri.v2 - tri.v0));
    return select(vec3<f32>(0.0), face.xyz, face.w > 0.0);
}

// Interpolated [along_mm, around_rad], `around` unwrapped relative to the first corner.
fn unwrap_around(x: f32, reference: f32) -> f32 {
    let d = x - reference;
    if d > PI {
        return x - TAU;
    } else if d < -PI {
        return x + TAU;
    }
    return x;
}

fn hit_surface_coords(tri: Corners, w: vec3<f32>) -> vec2<f32> {
    let sa = vertices[tri.i0].surface;
    let sb = vertices[tri.i1].surface;
    let sc = vertices[tri.i2].surface;
    return vec2<f32>(
        sa.x * w.x + sb.x * w.y + sc.x * w.z,
        sa.y * w.x + unwrap_around(sb.y, sa.y) * w.y + unwrap_around(sc.y, sa.y) * w.z,
    );
}

// ---- texture (render/texture.rs) --------------------------------------------------------------

// texture::branch_texture_offset: u32 wrapping arithmetic, exact in WGSL.
fn branch_texture_offset(branch_id: u32) -> vec2<f32> {
    var h = branch_id * 0x9e3779b1u + 0x7f4a7c15u;
    h ^= h >> 16u;
    h *= 0x85ebca6bu;
    h ^= h >> 13u;
    h *= 0xc2b2ae35u;
    h ^= h >> 16u;
    return vec2<f32>(f32(h & 0xffffu) * (1.0 / 65536.0), f32(h >> 16u) * (1.0 / 65536.0));
}

fn wrap_index(i: i32, n: i32) -> u32 {
    return u32(((i % n) + n) % n);
}

// MucosaTexture::sample: bilinear with wrap-around, texel centres at (i + 0.5) / size.
fn sample_texture(s: f32, t: f32) -> vec4<f32> {
    let w = i32(params.texture_along);
    let h = i32(params.texture_around);
    let x = (s - floor(s)) * f32(w) - 0.5;
    let y = (t - floor(t)) * f32(h) - 0.5;
    let x0 = floor(x);
    let y0 = floor(y);
    let fx = x - x0;
    let fy = y - y0;
    let i0 = wrap_index(i32(x0), w);
    let j0 = wrap_index(i32(y0), h);
    let i1 = (i0 + 1u) % u32(w);
    let j1 = (j0 + 1u) % u32(h);
    let t00 = texels[j0 * u32(w) + i0];
    let t10 = texels[j0 * u32(w) + i1];
    let t01 = texels[j1 * u32(w) + i0];
    let t11 = texels[j1 * u32(w) + i1];
    let top = t00 + (t10 - t00) * fx;
    let bottom = t01 + (t11 - t01) * fx;
    return top + (bottom - top) * fy;
}

// ---- shading (render/shading.rs) --------------------------------------------------------------

fn smoothstep_cpu(edge0: f32, edge1: f32, x: f32) -> f32 {
    let t = clamp((x - edge0) / (edge1 - edge0), 0.0, 1.0);
    return t * t * (3.0 - 2.0 * t);
}

fn mix3(a: vec3<f32>, b: vec3<f32>, t: f32) -> vec3<f32> {
    return a + (b - a) * t;
}

fn cartilage_ring(along_mm: f32, normal_world: vec3<f32>, strength: f32) -> f32 {
    if strength <= 0.0 {
        return 0.0;
    }
    let x = along_mm / params.ring_pitch_mm;
    let phase = x - floor(x);
    // Ring k is centred at (k + 1/2) pitches, as the CPU's `shading::cartilage_ring`.
    let half_width = 0.5 * params.ring_width;
    let d = abs(phase - 0.5);
    let soft = 0.12;
    let band = 1.0 - smoothstep_cpu(half_width - soft, half_width + soft, d);
    let membranous = smoothstep_cpu(0.35, 0.75, normal_world.y);
    return strength * band * (1.0 - membranous);
}

fn mucosa_albedo(pattern: vec4<f32>, ring: f32) -> vec3<f32> {
    var c = mix3(params.mucosa_rgb.xyz, params.mucosa_dark_rgb.xyz, params.mottle * pattern.x);
    c = mix3(c, params.cartilage_rgb.xyz, ring);
    let cover = 1.0 - 0.6 * ring;
    let v = fmax(params.vessel_strength * pattern.y, params.capillary_strength * pattern.z) * cover;
    return mix3(c, params.vessel_rgb.xyz, v);
}

fn wet_mucosa(albedo: vec3<f32>, wetness: f32, cos_incidence: f32, distance_mm: f32) -> vec3<f32> {
    let c = clamp(cos_incidence, 0.0, 1.0);
    let d2 = fmax(distance_mm * distance_mm, 1e-4);
    let irradiance = params.light_power / d2;
    let spec = params.specular_strength * (0.25 + 0.75 * wetness)
        * pow(c, params.specular_shininess);
    return (albedo * c + vec3<f32>(spec)) * irradiance;
}

fn vignetting(cos_theta: f32) -> f32 {
    let c2 = cos_theta * cos_theta;
    return 1.0 - params.vignetting * (1.0 - c2 * c2);
}

fn tone_map(radiance: f32) -> f32 {
    return 1.0 - exp(-params.exposure * fmax(radiance, 0.0));
}

fn linear_to_srgb(x_in: f32) -> f32 {
    let x = clamp(x_in, 0.0, 1.0);
    if x <= 0.0031308 {
        return 12.92 * x;
    }
    return 1.055 * pow(x, 1.0 / 2.4) - 0.055;
}

// shading::encode_srgb8 (round to nearest; `as u8` truncates and saturates).
fn encode_channel(r: f32) -> u32 {
    let x = linear_to_srgb(tone_map(r)) * 255.0 + 0.5;
    return u32(clamp(x, 0.0, 255.0));
}

fn shade(
    tri: Corners,
    w: vec3<f32>,
    t_mm: f32,
    n_out: vec3<f32>,
    dir_camera: vec3<f32>,
    dir_world: vec3<f32>,
) -> u32 {
    // The lumen-facing normal is −n_out and the view vector is −dir: their cosine is n_out·dir.
    let cos_incidence = dot(n_out, dir_world);
    let sc = hit_surface_coords(tri, w);
    let corner = vertices[hit_corner(tri, w)];
    let offset = branch_texture_offset(corner.branch_id);
    let s = sc.x / params.along_period_mm + offset.x;
    let t = sc.y * (1.0 / TAU) + offset.y;
    let pattern = sample_texture(s, t);
    let ring = cartilage_ring(sc.x, n_out, corner.cartilage);
    let albedo = mucosa_albedo(pattern, ring);
    let radiance = wet_mucosa(albedo, pattern.w, cos_incidence, t_mm) * vignetting(dir_camera.z);
    return encode_channel(radiance.x) | (encode_channel(radiance.y) << 8u)
        | (encode_channel(radiance.z) << 16u);
}

// ---- entry point ------------------------------------------------------------------------------

@compute @workgroup_size(8, 8, 1)
fn render(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x >= params.width || id.y >= params.height || id.z >= params.pose_count {
        return;
    }
    let n = params.pixel_count;
    let pixel = id.y * params.width + id.x;
    let base = id.z * 6u * n;
    let dir_camera = rays[pixel].xyz;
    let pose = poses[id.z];

    var depth_mm = 0.0;
    var branch = NO_BRANCH;
    var rgb = 0u;
    var normal_camera = vec3<f32>(0.0);
    if dir_camera.z > 0.0 {
        // Mat3 * Vec3 as glam evaluates it: x_axis·x + y_axis·y + z_axis·z.
        let dir_world = pose.x_axis.xyz * dir_camera.x + pose.y_axis.xyz * dir_camera.y
            + pose.z_axis.xyz * dir_camera.z;
        let inv_z = 1.0 / dir_camera.z;
        let hit = intersect_range(
            pose.origin_mm.xyz,
            dir_world,
            params.near_mm * inv_z,
            params.far_mm * inv_z,
        );
        if hit.slot != NO_HIT {
            depth_mm = hit.t * dir_camera.z;
            let tri = hit_corners(hit);
            let w = hit_weights(hit);
            if (params.channels & CHANNEL_IDS) != 0u {
                branch = vertices[hit_corner(tri, w)].branch_id;
            }
            if (params.channels & (CHANNEL_RGB | CHANNEL_NORMALS)) != 0u {
                let n_out = hit_normal_world(tri, w);
                if (params.channels & CHANNEL_RGB) != 0u {
                    rgb = shade(tri, w, hit.t, n_out, dir_camera, dir_world);
                }
                if (params.channels & CHANNEL_NORMALS) != 0u {
                    // camera_from_world = transpose(world_from_camera), applied to −n_out.
                    let m = -n_out;
                    normal_camera = vec3<f32>(
                        dot(pose.x_axis.xyz, m),
                        dot(pose.y_axis.xyz, m),
                        dot(pose.z_axis.xyz, m),
                    );
                }
            }
        }
    }
    frames[base + pixel] = bitcast<u32>(depth_mm);
    frames[base + n + pixel] = branch;
    frames[base + 2u * n + pixel] = rgb;
    let normals = base + 3u * n + 3u * pixel;
    frames[normals] = bitcast<u32>(normal_camera.x);
    frames[normals + 1u] = bitcast<u32>(normal_camera.y);
    frames[normals + 2u] = bitcast<u32>(normal_camera.z);
}
