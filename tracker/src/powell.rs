//! Powell's derivative-free minimiser, reproducing scipy's `minimize(method="Powell")`.
//!
//! The tracker minimises a cost it can only evaluate (each evaluation renders a candidate view),
//! so it needs a method without gradients. This is the algorithm scipy ships (Powell 1964 with
//! the direction-replacement test of Numerical Recipes' `powell`), step for step, so that results
//! and evaluation counts can be checked against scipy (see `tools/scipy_powell_reference.py`):
//!
//! 1. Start from the unit directions (or directions you give).
//! 2. One *sweep*: line-minimise along each direction in turn. Each line search brackets a
//!    minimum from step lengths 0 and 1 (scipy's `bracket`: golden growth 1.618034, parabolic
//!    extrapolation limited to 110 times the last step, at most 1000 rounds) and then refines it
//!    with Brent's method (parabolic steps guarded by golden sections, relative tolerance
//!    `100 · xtol` as scipy passes it, absolute floor 1e-11, at most 500 iterations). When no valid
//!    bracket is found the best of its three points is taken, as scipy's
//!    `_recover_from_bracket_error` does.
//! 3. Stop when `2 (f_old − f) ≤ ftol (|f_old| + |f|) + 1e-20` over a sweep, or when the
//!    iteration (sweep) or evaluation budget is spent.
//! 4. Otherwise evaluate the extrapolated point `2x − x_start`; when it is lower and Powell's test
//!    passes, line-minimise along `x − x_start` and let that direction replace the one of the
//!    largest decrease.
//!
//! Budgets follow scipy: with neither `maxiter` nor `maxfev` given both are `1000 · N`; with one
//! given the other is unlimited. An evaluation that would exceed `maxfev` is never made; the
//! search stops with the point reached by the last completed line search, as scipy does.
//!
//! Differences from scipy, all for costs that are not finite (scipy's results are unchanged for
//! finite costs):
//! - A NaN cost is read as `+∞` (a candidate that cannot be scored is never better than one
//!   that can); scipy lets NaN through its comparisons.
//! - A sweep that starts at `+∞` and ends finite does not apply the stop rule (scipy's bound is
//!   then `∞ ≤ ∞` and it would stop after one sweep); a sweep that starts and ends at `+∞` stops
//!   with [`PowellStatus::NotFinite`]; reaching `−∞` stops with [`PowellStatus::Converged`].
//! - scipy reports "maximum evaluations" whenever the budget is used up, even when the stop rule
//!   passed in the same sweep; here the status says why the loop ended.
//!
//! Everything is `f64` on fixed-size arrays: nothing is allocated, per evaluation or at all.
//! [`PowellOptions::reevaluate_line_start`] (default `true`, as scipy) re-evaluates the cost at
//! the start of every line search, which scipy's bracketing does; a deterministic cost returns
//! the value already known there, so turning it off saves one evaluation per line search and
//! leaves the path unchanged.

/// Scipy's golden growth factor in `bracket` (its literal, not the exact (1 + √5)/2).
const GOLD: f64 = 1.618034;
/// Below this, the parabolic denominator in `bracket` is clamped (scipy's `_verysmall_num`).
const VERY_SMALL: f64 = 1e-21;
/// Largest parabolic extrapolation in `bracket`, in units of the last step (scipy's default).
const GROW_LIMIT: f64 = 110.0;
/// Rounds of `bracket` before it gives up (scipy's default `maxiter`).
const BRACKET_MAX_ROUNDS: usize = 1000;
/// Golden-section fraction in Brent's method, (3 − √5)/2 as scipy writes it.
const BRENT_GOLDEN: f64 = 0.381_966_0;
/// Absolute floor of Brent's tolerance (scipy's `_mintol`).
const BRENT_MIN_TOL: f64 = 1.0e-11;
/// Iterations of Brent's method per line search (scipy's default).
const BRENT_MAX_ITER: usize = 500;
/// scipy's line searches use `xtol · 100` as Brent's relative tolerance.
const LINE_TOL_PER_XTOL: f64 = 100.0;
/// Default sweep and evaluation budget per dimension when neither is given (scipy: `1000 · N`).
const BUDGET_PER_DIMENSION: usize = 1000;

/// Settings of [`minimize`]; the defaults are scipy's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PowellOptions {
    /// Relative step tolerance; line searches use `100 · xtol` as Brent's tolerance (scipy's
    /// `xtol`, default 1e-4). Finite and `≥ 0`.
    pub xtol: f64,
    /// Relative decrease over a sweep below which the search stops (scipy's `ftol`, default
    /// 1e-4). Finite and `≥ 0`.
    pub ftol: f64,
    /// Most sweeps (scipy's `maxiter`); `None` follows scipy's rule (see the module docs). At
    /// least one sweep is always made.
    pub maxiter: Option<usize>,
    /// Most cost evaluations, the start included (scipy's `maxfev`); `None` follows scipy's rule.
    /// At least 1.
    pub maxfev: Option<usize>,
    /// Evaluate the cost again at the start of every line search, as scipy does (`true`, the
    /// default, reproduces scipy's evaluation counts); `false` reuses the known value and saves
    /// one evaluation per line search without changing the path of a deterministic cost.
    pub reevaluate_line_start: bool,
    /// Absolute floor of each line search's tolerance on the step length (scipy's `_mintol`,
    /// 1e-11, the default). Brent's tolerance is `100 · xtol · |α| + line_abs_tol`, so when the
    /// line minimum is at `α ≈ 0` (the point is already best along that direction) scipy
    /// shrinks the bracket to ~1e-11 — dozens of evaluations. A cost with a natural resolution
    /// (0.01 mm for a pose) can stop there instead. Finite and `≥ 0`.
    pub line_abs_tol: f64,
}

impl Default for PowellOptions {
    fn default() -> Self {
        Self {
            xtol: 1e-4,
            ftol: 1e-4,
            maxiter: None,
            maxfev: None,
            reevaluate_line_start: true,
            line_abs_tol: BRENT_MIN_TOL,
        }
    }
}

/// Why [`minimize`] stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PowellStatus {
    /// The stop rule `2 (f_old − f) ≤ ftol (|f_old| + |f|) + 1e-20` passed (or the cost reached
    /// `−∞`).
    Converged,
    /// The evaluation budget `maxfev` was used up.
    MaxFev,
    /// The sweep budget `maxiter` was used up.
    MaxIter,
    /// A whole sweep found only infinite (or NaN) costs.
    NotFinite,
}

/// What [`minimize`] found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PowellResult<const N: usize> {
    /// The best point reached.
    pub x: [f64; N],
    /// The cost there (`+∞` where the cost was NaN).
    pub f: f64,
    /// Cost evaluations made, the start included.
    pub nfev: usize,
    /// Sweeps completed (scipy's `nit`).
    pub nit: usize,
    /// Line searches started (useful to compare counts with `reevaluate_line_start` off).
    pub line_searches: usize,
    /// Whether the stop rule passed ([`PowellStatus::Converged`]).
    pub converged: bool,
    /// Why the search stopped.
    pub status: PowellStatus,
    /// The final direction set (scipy's `direc`), rows are directions; a tracker can pass it to
    /// the next frame's search.
    pub directions: [[f64; N]; N],
}

/// Bad settings or start for [`minimize`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PowellError {
    /// A start coordinate is NaN or infinite.
    #[error("powell start x0[{index}] = {value} is not finite; the start point must be finite")]
    StartNotFinite {
        /// The coordinate.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// `xtol` is negative or not finite.
    #[error(
        "powell xtol = {value} is not allowed; it must be finite and >= 0 (scipy's default is 1e-4)"
    )]
    Xtol {
        /// The value given.
        value: f64,
    },
    /// `ftol` is negative or not finite.
    #[error(
        "powell ftol = {value} is not allowed; it must be finite and >= 0 (scipy's default is 1e-4)"
    )]
    Ftol {
        /// The value given.
        value: f64,
    },
    /// `line_abs_tol` is negative or not finite.
    #[error(
        "powell line_abs_tol = {value} is not allowed; it must be finite and >= 0 (scipy's is 1e-11)"
    )]
    LineAbsTol {
        /// The value given.
        value: f64,
    },
    /// `maxfev` is zero: the start itself needs one evaluation.
    #[error(
        "powell maxfev = 0 is not allowed; it must be at least 1 (the start point is evaluated)"
    )]
    MaxFevZero,
    /// A start direction has a component that is NaN or infinite.
    #[error("powell direction {index} has a non-finite component; directions must be finite")]
    DirectionNotFinite {
        /// The direction (row).
        index: usize,
    },
}

/// Minimises `cost` from `x0` along the unit directions (scipy's default start).
///
/// ```
/// use bronchosim_tracker::powell::{minimize, PowellOptions};
/// let result = minimize(
///     |x: &[f64; 2]| (x[0] - 3.0).powi(2) + 10.0 * (x[1] + 1.0).powi(2),
///     [0.0, 0.0],
///     &PowellOptions::default(),
/// )
/// .expect("finite start and default options");
/// assert!(result.converged);
/// assert!((result.x[0] - 3.0).abs() < 1e-6 && (result.x[1] + 1.0).abs() < 1e-6);
/// ```
pub fn minimize<const N: usize, F>(
    cost: F,
    x0: [f64; N],
    options: &PowellOptions,
) -> Result<PowellResult<N>, PowellError>
where
    F: FnMut(&[f64; N]) -> f64,
{
    let mut directions = [[0.0; N]; N];
    for (i, row) in directions.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    minimize_with_directions(cost, x0, directions, options)
}

/// Minimises `cost` from `x0` starting with the given directions (rows; scipy's `direc`).
///
/// Directions should span the space (scipy only warns when they do not: coordinates outside
/// their span are then never moved). A zero direction is skipped without evaluations.
pub fn minimize_with_directions<const N: usize, F>(
    cost: F,
    x0: [f64; N],
    directions: [[f64; N]; N],
    options: &PowellOptions,
) -> Result<PowellResult<N>, PowellError>
where
    F: FnMut(&[f64; N]) -> f64,
{
    if let Some((index, &value)) = x0.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(PowellError::StartNotFinite { index, value });
    }
    if !(options.xtol.is_finite() && options.xtol >= 0.0) {
        return Err(PowellError::Xtol {
            value: options.xtol,
        });
    }
    if !(options.ftol.is_finite() && options.ftol >= 0.0) {
        return Err(PowellError::Ftol {
            value: options.ftol,
        });
    }
    if !(options.line_abs_tol.is_finite() && options.line_abs_tol >= 0.0) {
        return Err(PowellError::LineAbsTol {
            value: options.line_abs_tol,
        });
    }
    if options.maxfev == Some(0) {
        return Err(PowellError::MaxFevZero);
    }
    if let Some(index) = directions
        .iter()
        .position(|d| d.iter().any(|v| !v.is_finite()))
    {
        return Err(PowellError::DirectionNotFinite { index });
    }

    let default_budget = BUDGET_PER_DIMENSION.saturating_mul(N.max(1));
    let (maxiter, maxfev) = match (options.maxiter, options.maxfev) {
        (None, None) => (default_budget, default_budget),
        (None, Some(fev)) => (usize::MAX, fev),
        (Some(iter), None) => (iter, usize::MAX),
        (Some(iter), Some(fev)) => (iter, fev),
    };
    let mut objective = Objective {
        cost,
        nfev: 0,
        maxfev,
    };
    let line = LineSettings {
        tol: options.xtol * LINE_TOL_PER_XTOL,
        abs_tol: options.line_abs_tol,
        reevaluate_start: options.reevaluate_line_start,
    };
    let mut state = State {
        x: x0,
        // maxfev >= 1 was checked above, so the start is always evaluated.
        f: objective.eval(&x0).unwrap_or(f64::INFINITY),
        directions,
        nit: 0,
        line_searches: 0,
    };
    let status = match run(&mut objective, &mut state, &line, options.ftol, maxiter) {
        Ok(status) => status,
        Err(Exhausted) => PowellStatus::MaxFev,
    };
    Ok(PowellResult {
        x: state.x,
        f: state.f,
        nfev: objective.nfev,
        nit: state.nit,
        line_searches: state.line_searches,
        converged: status == PowellStatus::Converged,
        status,
        directions: state.directions,
    })
}

/// The evaluation budget ran out: the evaluation was not made.
struct Exhausted;

/// The cost with its evaluation counter and budget.
struct Objective<F> {
    cost: F,
    nfev: usize,
    maxfev: usize,
}

impl<F> Objective<F> {
    /// Evaluates the cost, reading NaN as `+∞`; refuses when the budget is spent.
    fn eval<const N: usize>(&mut self, x: &[f64; N]) -> Result<f64, Exhausted>
    where
        F: FnMut(&[f64; N]) -> f64,
    {
        if self.nfev >= self.maxfev {
            return Err(Exhausted);
        }
        self.nfev += 1;
        let value = (self.cost)(x);
        Ok(if value.is_nan() { f64::INFINITY } else { value })
    }

    /// Evaluates the cost at `p + alpha · d`.
    fn eval_along<const N: usize>(
        &mut self,
        p: &[f64; N],
        d: &[f64; N],
        alpha: f64,
    ) -> Result<f64, Exhausted>
    where
        F: FnMut(&[f64; N]) -> f64,
    {
        self.eval(&along(p, d, alpha))
    }
}

/// The search's evolving state, kept outside [`run`] so a budget stop keeps the last point.
struct State<const N: usize> {
    x: [f64; N],
    f: f64,
    directions: [[f64; N]; N],
    nit: usize,
    line_searches: usize,
}

/// Line-search settings shared by every search of one minimisation.
struct LineSettings {
    /// Brent's relative tolerance on the step length.
    tol: f64,
    /// Absolute floor of that tolerance.
    abs_tol: f64,
    /// Whether the start of each line is evaluated again (scipy) or its value reused.
    reevaluate_start: bool,
}

/// `p + alpha · d`, written as scipy evaluates it (`alpha * d` first, then the sum).
fn along<const N: usize>(p: &[f64; N], d: &[f64; N], alpha: f64) -> [f64; N] {
    let mut out = *p;
    for (o, &di) in out.iter_mut().zip(d) {
        *o += alpha * di;
    }
    out
}

/// The sweeps; returns why they ended, or [`Exhausted`] when the budget stopped a line search.
fn run<const N: usize, F>(
    objective: &mut Objective<F>,
    state: &mut State<N>,
    line: &LineSettings,
    ftol: f64,
    maxiter: usize,
) -> Result<PowellStatus, Exhausted>
where
    F: FnMut(&[f64; N]) -> f64,
{
    let mut sweep_start = state.x;
    loop {
        let f_start = state.f;
        let mut biggest = 0;
        let mut delta = 0.0;
        for i in 0..N {
            let f_before = state.f;
            let direction = state.directions[i];
            let (f, x, _) = line_search(objective, state, &direction, line)?;
            state.f = f;
            state.x = x;
            if f_before - state.f > delta {
                delta = f_before - state.f;
                biggest = i;
            }
        }
        state.nit += 1;

        let f_end = state.f;
        if f_end == f64::NEG_INFINITY {
            return Ok(PowellStatus::Converged);
        }
        if f_start == f64::INFINITY && f_end == f64::INFINITY {
            return Ok(PowellStatus::NotFinite);
        }
        // A sweep that left an infinite start has made unbounded progress: keep going.
        if f_start.is_finite() {
            let bound = ftol * (f_start.abs() + f_end.abs()) + 1e-20;
            if 2.0 * (f_start - f_end) <= bound {
                return Ok(PowellStatus::Converged);
            }
        }
        if objective.nfev >= objective.maxfev {
            return Ok(PowellStatus::MaxFev);
        }
        if state.nit >= maxiter {
            return Ok(PowellStatus::MaxIter);
        }

        // Extrapolate along the sweep's net move; adopt it as a direction when Powell's test
        // says the function is not too curved along it and the decrease is not one direction's.
        let mut sweep_move = [0.0; N];
        for (m, (&now, &then)) in sweep_move.iter_mut().zip(state.x.iter().zip(&sweep_start)) {
            *m = now - then;
        }
        sweep_start = state.x;
        let f_extrapolated = objective.eval_along(&state.x, &sweep_move, 1.0)?;
        if f_start > f_extrapolated {
            let a = f_start - f_end - delta;
            let b = f_start - f_extrapolated;
            let t = 2.0 * (f_start + f_extrapolated - 2.0 * f_end) * (a * a) - delta * (b * b);
            if t < 0.0 {
                let (f, x, step) = line_search(objective, state, &sweep_move, line)?;
                state.f = f;
                state.x = x;
                if step.iter().any(|&v| v != 0.0) {
                    state.directions[biggest] = state.directions[N - 1];
                    state.directions[N - 1] = step;
                }
            }
        }
    }
}

/// Minimises the cost along `direction` from `state.x` (whose cost is `state.f`); returns the
/// cost at the minimum, the new point and the step taken (`alpha · direction`), as scipy's
/// `_linesearch_powell`.
fn line_search<const N: usize, F>(
    objective: &mut Objective<F>,
    state: &mut State<N>,
    direction: &[f64; N],
    line: &LineSettings,
) -> Result<(f64, [f64; N], [f64; N]), Exhausted>
where
    F: FnMut(&[f64; N]) -> f64,
{
    if direction.iter().all(|&v| v == 0.0) {
        return Ok((state.f, state.x, *direction));
    }
    state.line_searches += 1;
    let p = state.x;
    let known_start = (!line.reevaluate_start).then_some(state.f);
    let mut phi = |alpha: f64| objective.eval_along(&p, direction, alpha);
    let (alpha, f) = match bracket(&mut phi, known_start)? {
        Bracket::Valid(b) => brent(&mut phi, &b, line.tol, line.abs_tol)?,
        Bracket::Invalid(b) => b.best(),
    };
    let mut step = *direction;
    for s in &mut step {
        *s *= alpha;
    }
    let mut x = p;
    for (xi, &si) in x.iter_mut().zip(&step) {
        *xi += si;
    }
    Ok((f, x, step))
}

/// Three step lengths and their costs from [`bracket`].
#[derive(Clone, Copy, Debug)]
struct Triple {
    xa: f64,
    xb: f64,
    xc: f64,
    fa: f64,
    fb: f64,
    fc: f64,
}

impl Triple {
    /// The lowest of the three (the first on ties, as `numpy.argmin`).
    fn best(&self) -> (f64, f64) {
        let mut best = (self.xa, self.fa);
        for (x, f) in [(self.xb, self.fb), (self.xc, self.fc)] {
            if f < best.1 {
                best = (x, f);
            }
        }
        best
    }
}

/// The outcome of bracketing: a valid bracket `fb` below both ends with `xb` between them, or
/// the last three points when none was found.
enum Bracket {
    Valid(Triple),
    Invalid(Triple),
}

/// scipy's `bracket` from step lengths 0 and 1: walk downhill, growing the step by the golden
/// factor or by parabolic extrapolation, until the cost rises again.
fn bracket<P>(phi: &mut P, known_at_zero: Option<f64>) -> Result<Bracket, Exhausted>
where
    P: FnMut(f64) -> Result<f64, Exhausted>,
{
    let (mut xa, mut xb) = (0.0_f64, 1.0_f64);
    let mut fa = match known_at_zero {
        Some(f) => f,
        None => phi(xa)?,
    };
    let mut fb = phi(xb)?;
    if fa < fb {
        std::mem::swap(&mut xa, &mut xb);
        std::mem::swap(&mut fa, &mut fb);
    }
    let mut xc = xb + GOLD * (xb - xa);
    let mut fc = phi(xc)?;
    let mut rounds = 0;
    while fc < fb {
        let tmp1 = (xb - xa) * (fb - fc);
        let tmp2 = (xb - xc) * (fb - fa);
        let val = tmp2 - tmp1;
        let denom = if val.abs() < VERY_SMALL {
            2.0 * VERY_SMALL
        } else {
            2.0 * val
        };
        let mut w = xb - ((xb - xc) * tmp2 - (xb - xa) * tmp1) / denom;
        let wlim = xb + GROW_LIMIT * (xc - xb);
        if rounds > BRACKET_MAX_ROUNDS {
            // scipy raises here; a line search that cannot bracket keeps its best point.
            return Ok(Bracket::Invalid(Triple {
                xa,
                xb,
                xc,
                fa,
                fb,
                fc,
            }));
        }
        rounds += 1;
        let fw;
        if (w - xc) * (xb - w) > 0.0 {
            // The parabola's minimum lies between xb and xc.
            let f = phi(w)?;
            if f < fc {
                xa = xb;
                xb = w;
                fa = fb;
                fb = f;
                break;
            } else if f > fb {
                xc = w;
                fc = f;
                break;
            }
            w = xc + GOLD * (xc - xb);
            fw = phi(w)?;
        } else if (w - wlim) * (wlim - xc) >= 0.0 {
            // The parabola points beyond the growth limit: clamp.
            w = wlim;
            fw = phi(w)?;
        } else if (w - wlim) * (xc - w) > 0.0 {
            // Beyond xc but within the limit.
            let f = phi(w)?;
            if f < fc {
                xb = xc;
                xc = w;
                w = xc + GOLD * (xc - xb);
                fb = fc;
                fc = f;
                fw = phi(w)?;
            } else {
                fw = f;
            }
        } else {
            w = xc + GOLD * (xc - xb);
            fw = phi(w)?;
        }
        xa = xb;
        xb = xc;
        xc = w;
        fa = fb;
        fb = fc;
        fc = fw;
    }
    let triple = Triple {
        xa,
        xb,
        xc,
        fa,
        fb,
        fc,
    };
    let lowest = (fb < fc && fb <= fa) || (fb < fa && fb <= fc);
    let between = (xa < xb && xb < xc) || (xc < xb && xb < xa);
    let finite = xa.is_finite() && xb.is_finite() && xc.is_finite();
    Ok(if lowest && between && finite {
        Bracket::Valid(triple)
    } else {
        Bracket::Invalid(triple)
    })
}

/// Brent's minimiser inside a valid bracket (scipy's `Brent.optimize`): parabolic
/// interpolation through the three best points when it steps inside the bracket and shrinks
/// fast enough, golden sections otherwise. Returns the step length and its cost.
fn brent<P>(phi: &mut P, bracket: &Triple, tol: f64, abs_tol: f64) -> Result<(f64, f64), Exhausted>
where
    P: FnMut(f64) -> Result<f64, Exhausted>,
{
    let (mut a, mut b) = if bracket.xa < bracket.xc {
        (bracket.xa, bracket.xc)
    } else {
        (bracket.xc, bracket.xa)
    };
    let (mut x, mut w, mut v) = (bracket.xb, bracket.xb, bracket.xb);
    let (mut fx, mut fw, mut fv) = (bracket.fb, bracket.fb, bracket.fb);
    let mut deltax: f64 = 0.0;
    let mut rat: f64 = 0.0;
    for _ in 0..BRENT_MAX_ITER {
        let tol1 = tol * x.abs() + abs_tol;
        let tol2 = 2.0 * tol1;
        let xmid = 0.5 * (a + b);
        if (x - xmid).abs() < tol2 - 0.5 * (b - a) {
            break;
        }
        if deltax.abs() <= tol1 {
            deltax = if x >= xmid { a - x } else { b - x };
            rat = BRENT_GOLDEN * deltax;
        } else {
            let tmp1 = (x - w) * (fx - fv);
            let mut tmp2 = (x - v) * (fx - fw);
            let mut p = (x - v) * tmp2 - (x - w) * tmp1;
            tmp2 = 2.0 * (tmp2 - tmp1);
            if tmp2 > 0.0 {
                p = -p;
            }
            tmp2 = tmp2.abs();
            let dx_temp = deltax;
            deltax = rat;
            if p > tmp2 * (a - x) && p < tmp2 * (b - x) && p.abs() < (0.5 * tmp2 * dx_temp).abs() {
                rat = p * 1.0 / tmp2;
                let u = x + rat;
                if (u - a) < tol2 || (b - u) < tol2 {
                    rat = if xmid - x >= 0.0 { tol1 } else { -tol1 };
                }
            } else {
                deltax = if x >= xmid { a - x } else { b - x };
                rat = BRENT_GOLDEN * deltax;
            }
        }
        let u = if rat.abs() < tol1 {
            if rat >= 0.0 { x + tol1 } else { x - tol1 }
        } else {
            x + rat
        };
        let fu = phi(u)?;
        if fu > fx {
            if u < x {
                a = u;
            } else {
                b = u;
            }
            if fu <= fw || w == x {
                v = w;
                w = u;
                fv = fw;
                fw = fu;
            } else if fu <= fv || v == x || v == w {
                v = u;
                fv = fu;
            }
        } else {
            if u >= x {
                a = x;
            } else {
                b = x;
            }
            v = w;
            w = x;
            x = u;
            fv = fw;
            fw = fx;
            fx = fu;
        }
    }
    Ok((x, fx))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scipy result recorded by `tools/scipy_powell_reference.py`.
    struct Reference<const N: usize> {
        x: [f64; N],
        fun: f64,
        nfev: usize,
        nit: usize,
    }

    // Recorded with scipy 1.17.1, numpy 2.4.6 on this project's Linux x86-64 machine. Observed:
    // x and fun agree bit for bit and nfev, nit exactly; the tests demand x within 1e-4 and
    // exact counts.
    // Regenerate: `pip install scipy && python3 tools/scipy_powell_reference.py`, and paste the
    // printed constants here. The test functions below mirror that script term by term.
    const SCIPY_ROSENBROCK_2D: Reference<2> = Reference {
        x: [1.0000000000000888, 1.0000000000001876],
        fun: 1.787262988391355e-26,
        nfev: 607,
        nit: 23,
    };
    const SCIPY_ROSENBROCK_4D: Reference<4> = Reference {
        x: [
            0.9999999999945335,
            0.9999999999925061,
            0.9999999999768998,
            0.9999999999543407,
        ],
        fun: 8.41281105286076e-21,
        nfev: 1188,
        nit: 26,
    };
    const SCIPY_SHIFTED_QUADRATIC: Reference<3> = Reference {
        x: [3.0, -2.0, 0.4999999999999999],
        fun: 3.0814879110195774e-33,
        nfev: 49,
        nit: 2,
    };
    const SCIPY_ROTATED_QUADRATIC: Reference<2> = Reference {
        x: [0.99999999999996, 2.0000000000000373],
        fun: 2.734476656671285e-24,
        nfev: 59,
        nit: 3,
    };
    // scipy: success = False, status = 1 (maxfev).
    const SCIPY_ROSENBROCK_2D_MAXFEV_60: Reference<2> = Reference {
        x: [-0.9728446342020208, 0.9675735799036309],
        fun: 3.9368350785438904,
        nfev: 60,
        nit: 2,
    };
    // direc = [[1, 1], [0, 0.5]].
    const SCIPY_ROSENBROCK_2D_DIREC: Reference<2> = Reference {
        x: [0.999999999999994, 0.9999999999999872],
        fun: 9.633963805011607e-29,
        nfev: 609,
        nit: 23,
    };
    // scipy's function returns +inf in the wall (7 evaluations did); ours returns NaN there.
    const SCIPY_WALLED_QUADRATIC: Reference<2> = Reference {
        x: [1.1612903225795685, -0.6451612903379271],
        fun: -0.30645161290322587,
        nfev: 104,
        nit: 3,
    };

    fn rosenbrock<const N: usize>(x: &[f64; N]) -> f64 {
        let mut s = 0.0;
        for i in 0..N - 1 {
            let a = x[i + 1] - x[i] * x[i];
            let b = 1.0 - x[i];
            s += 100.0 * a * a + b * b;
        }
        s
    }

    const SHIFT_CENTRE: [f64; 3] = [3.0, -2.0, 0.5];
    const SHIFT_WEIGHT: [f64; 3] = [1.0, 4.0, 0.25];

    fn shifted_quadratic(x: &[f64; 3]) -> f64 {
        let mut s = 0.0;
        for ((xi, centre), weight) in x.iter().zip(SHIFT_CENTRE).zip(SHIFT_WEIGHT) {
            let d = xi - centre;
            s += weight * d * d;
        }
        s
    }

    /// Condition number 1000, axes rotated by 30°, minimum at (1, 2).
    fn rotated_quadratic(x: &[f64; 2]) -> f64 {
        let angle = std::f64::consts::PI / 6.0;
        let (s, c) = (angle.sin(), angle.cos());
        let dx = x[0] - 1.0;
        let dy = x[1] - 2.0;
        let u = c * dx + s * dy;
        let v = c * dy - s * dx;
        u * u + 1000.0 * v * v
    }

    /// A quadratic with a wall of NaN where x0 > 2 or x1 > 2 (scipy's copy returns +inf).
    fn walled_quadratic(x: &[f64; 2]) -> f64 {
        if x[0] > 2.0 || x[1] > 2.0 {
            return f64::NAN;
        }
        let a = x[0] - 1.0;
        let b = x[1] + 0.5;
        a * a + 2.0 * b * b + 0.5 * x[0] * x[1]
    }

    fn assert_matches<const N: usize>(name: &str, got: &PowellResult<N>, want: &Reference<N>) {
        for i in 0..N {
            assert!(
                (got.x[i] - want.x[i]).abs() < 1e-4,
                "{name}: x[{i}] = {} but scipy has {}",
                got.x[i],
                want.x[i]
            );
        }
        assert!(
            (got.f - want.fun).abs() <= 1e-8 * (1.0 + want.fun.abs()),
            "{name}: f = {} but scipy has {}",
            got.f,
            want.fun
        );
        // The algorithm is scipy's step for step on the same IEEE operations, so the counts
        // agree exactly; a difference means a step of the algorithm changed.
        assert_eq!(got.nfev, want.nfev, "{name}: nfev");
        assert_eq!(got.nit, want.nit, "{name}: nit");
    }

    fn defaults() -> PowellOptions {
        PowellOptions::default()
    }

    #[test]
    fn rosenbrock_2d_matches_scipy() {
        let r = minimize(rosenbrock::<2>, [-1.2, 1.0], &defaults()).expect("valid start");
        assert_matches("rosenbrock 2-D", &r, &SCIPY_ROSENBROCK_2D);
        assert!(r.converged);
        assert_eq!(r.status, PowellStatus::Converged);
        // The known answer, independent of scipy.
        assert!((r.x[0] - 1.0).abs() < 1e-6 && (r.x[1] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn rosenbrock_4d_matches_scipy() {
        let r =
            minimize(rosenbrock::<4>, [-1.2, 1.0, -1.2, 1.0], &defaults()).expect("valid start");
        assert_matches("rosenbrock 4-D", &r, &SCIPY_ROSENBROCK_4D);
        assert!(r.converged);
        assert!(r.x.iter().all(|v| (v - 1.0).abs() < 1e-6), "{:?}", r.x);
    }

    #[test]
    fn shifted_quadratic_matches_scipy() {
        let r = minimize(shifted_quadratic, [0.0; 3], &defaults()).expect("valid start");
        assert_matches("shifted quadratic", &r, &SCIPY_SHIFTED_QUADRATIC);
        for (xi, centre) in r.x.iter().zip(SHIFT_CENTRE) {
            assert!((xi - centre).abs() < 1e-9);
        }
    }

    #[test]
    fn rotated_ill_conditioned_quadratic_matches_scipy() {
        let r = minimize(rotated_quadratic, [-3.0, 4.0], &defaults()).expect("valid start");
        assert_matches("rotated quadratic", &r, &SCIPY_ROTATED_QUADRATIC);
        assert!((r.x[0] - 1.0).abs() < 1e-6 && (r.x[1] - 2.0).abs() < 1e-6);
    }

    #[test]
    fn maxfev_stops_where_scipy_stops() {
        let options = PowellOptions {
            maxfev: Some(60),
            ..defaults()
        };
        let r = minimize(rosenbrock::<2>, [-1.2, 1.0], &options).expect("valid start");
        assert_matches("rosenbrock maxfev 60", &r, &SCIPY_ROSENBROCK_2D_MAXFEV_60);
        assert_eq!(r.status, PowellStatus::MaxFev);
        assert!(!r.converged);
        assert!(r.nfev <= 60);
    }

    #[test]
    fn given_directions_match_scipy() {
        let r = minimize_with_directions(
            rosenbrock::<2>,
            [-1.2, 1.0],
            [[1.0, 1.0], [0.0, 0.5]],
            &defaults(),
        )
        .expect("valid start");
        assert_matches(
            "rosenbrock, given directions",
            &r,
            &SCIPY_ROSENBROCK_2D_DIREC,
        );
    }

    #[test]
    fn nan_costs_read_as_infinite_and_match_scipy_with_inf() {
        let r = minimize(walled_quadratic, [-4.0, -4.0], &defaults()).expect("valid start");
        assert_matches("walled quadratic", &r, &SCIPY_WALLED_QUADRATIC);
        assert!(r.f.is_finite());
        // The analytic minimum (36/31, −0.5 − 36/248) lies inside the wall.
        assert!((r.x[0] - 36.0 / 31.0).abs() < 1e-6);
        assert!((r.x[1] - (-0.5 - 36.0 / 248.0)).abs() < 1e-6);
    }

    #[test]
    fn reusing_the_line_start_keeps_the_path_and_saves_one_evaluation_per_line() {
        let reuse = PowellOptions {
            reevaluate_line_start: false,
            ..defaults()
        };
        let scipy_like =
            minimize(rosenbrock::<4>, [-1.2, 1.0, -1.2, 1.0], &defaults()).expect("valid start");
        let lean = minimize(rosenbrock::<4>, [-1.2, 1.0, -1.2, 1.0], &reuse).expect("valid start");
        assert_eq!(lean.x, scipy_like.x, "same path, bit for bit");
        assert_eq!(lean.f.to_bits(), scipy_like.f.to_bits());
        assert_eq!(lean.nit, scipy_like.nit);
        assert_eq!(lean.line_searches, scipy_like.line_searches);
        assert_eq!(lean.nfev + lean.line_searches, scipy_like.nfev);
    }

    #[test]
    fn maxiter_limits_sweeps() {
        let options = PowellOptions {
            maxiter: Some(3),
            ..defaults()
        };
        let r = minimize(rosenbrock::<2>, [-1.2, 1.0], &options).expect("valid start");
        assert_eq!(r.nit, 3);
        assert_eq!(r.status, PowellStatus::MaxIter);
        assert!(!r.converged);
        // Still downhill from the start.
        assert!(r.f < rosenbrock(&[-1.2, 1.0]));
    }

    #[test]
    fn default_budget_is_a_thousand_evaluations_per_dimension() {
        // A cost that falls with every call, wherever it is asked, never satisfies the stop
        // rule, so only the budget stops it: 1000 · N evaluations, as scipy.
        fn falling<const N: usize>() -> PowellResult<N> {
            let mut calls = 0u32;
            minimize(
                |_: &[f64; N]| {
                    calls += 1;
                    -f64::from(calls)
                },
                [0.5; N],
                &PowellOptions::default(),
            )
            .expect("valid start")
        }
        let two = falling::<2>();
        assert_eq!((two.nfev, two.status), (2000, PowellStatus::MaxFev));
        let three = falling::<3>();
        assert_eq!((three.nfev, three.status), (3000, PowellStatus::MaxFev));
        // With only maxiter given, evaluations are not limited by the default.
        let options = PowellOptions {
            maxiter: Some(1),
            ..defaults()
        };
        let mut calls = 0u32;
        let r = minimize(
            |_: &[f64; 2]| {
                calls += 1;
                -f64::from(calls)
            },
            [0.5; 2],
            &options,
        )
        .expect("valid start");
        assert!(r.nfev > 2000, "{}", r.nfev);
        assert_eq!((r.nit, r.status), (1, PowellStatus::MaxIter));
    }

    #[test]
    fn nan_everywhere_stops_without_panicking() {
        let r = minimize(|_: &[f64; 6]| f64::NAN, [0.0; 6], &defaults()).expect("valid start");
        assert_eq!(r.status, PowellStatus::NotFinite);
        assert_eq!(r.f, f64::INFINITY);
        assert_eq!(
            r.x, [0.0; 6],
            "nothing better was found, so it stays at the start"
        );
        assert!(r.nfev < 200, "gives up after one sweep, used {}", r.nfev);
    }

    #[test]
    fn nan_start_recovers_to_a_finite_minimum() {
        // NaN at the start only: the first sweep leaves it, and the stop rule must not fire on
        // the infinite decrease (scipy would stop after that sweep).
        let r = minimize(
            |x: &[f64; 2]| {
                if x == &[0.0, 0.0] {
                    f64::NAN
                } else {
                    (x[0] - 2.0).powi(2) + (x[1] - 1.0).powi(2)
                }
            },
            [0.0, 0.0],
            &defaults(),
        )
        .expect("valid start");
        assert!(r.converged);
        assert!((r.x[0] - 2.0).abs() < 1e-6 && (r.x[1] - 1.0).abs() < 1e-6);
        assert!(r.nit >= 2);
    }

    #[test]
    fn unbounded_cost_does_not_hang() {
        let r = minimize(|x: &[f64; 1]| -x[0], [0.0], &defaults()).expect("valid start");
        assert!(r.f < -1e6, "walked far downhill: {}", r.f);
        assert!(r.nfev <= 1000);
    }

    /// A coordinate already at its minimum costs scipy dozens of evaluations (Brent shrinks its
    /// bracket around α = 0 to 1e-11); an absolute floor stops it at the floor's resolution.
    #[test]
    fn absolute_line_tolerance_saves_evaluations_where_no_step_is_needed() {
        // Kinks at the minimum (as a rendered cost has) defeat the parabolic steps.
        let f = |x: &[f64; 3]| (x[0] - 1.0).powi(2) + x[1].abs() + 2.0 * x[2].abs();
        let scipy = minimize(f, [0.0; 3], &defaults()).expect("valid");
        let floored = minimize(
            f,
            [0.0; 3],
            &PowellOptions {
                line_abs_tol: 1e-3,
                ..defaults()
            },
        )
        .expect("valid");
        assert!(
            floored.nfev * 2 < scipy.nfev,
            "{} vs {}",
            floored.nfev,
            scipy.nfev
        );
        assert!((floored.x[0] - 1.0).abs() < 1e-2, "{:?}", floored.x);
        assert!(floored.x[1].abs() < 1e-2 && floored.x[2].abs() < 1e-2);
        let bad = PowellOptions {
            line_abs_tol: -1.0,
            ..defaults()
        };
        assert!(matches!(
            minimize(f, [0.0; 3], &bad),
            Err(PowellError::LineAbsTol { .. })
        ));
    }

    #[test]
    fn zero_direction_is_skipped() {
        let r = minimize_with_directions(
            |x: &[f64; 2]| (x[0] - 1.0).powi(2) + (x[1] - 1.0).powi(2),
            [0.0, 0.0],
            [[1.0, 0.0], [0.0, 0.0]],
            &defaults(),
        )
        .expect("valid start");
        assert!((r.x[0] - 1.0).abs() < 1e-6);
        assert_eq!(
            r.x[1], 0.0,
            "the second coordinate is outside the directions' span"
        );
    }

    #[test]
    fn bad_settings_are_errors() {
        let f = |x: &[f64; 2]| x[0] * x[0] + x[1] * x[1];
        assert!(matches!(
            minimize(f, [f64::NAN, 0.0], &defaults()),
            Err(PowellError::StartNotFinite { index: 0, .. })
        ));
        assert!(matches!(
            minimize(f, [0.0, f64::INFINITY], &defaults()),
            Err(PowellError::StartNotFinite { index: 1, .. })
        ));
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let xtol = PowellOptions {
                xtol: bad,
                ..defaults()
            };
            assert!(matches!(
                minimize(f, [1.0, 1.0], &xtol),
                Err(PowellError::Xtol { .. })
            ));
            let ftol = PowellOptions {
                ftol: bad,
                ..defaults()
            };
            assert!(matches!(
                minimize(f, [1.0, 1.0], &ftol),
                Err(PowellError::Ftol { .. })
            ));
        }
        let no_budget = PowellOptions {
            maxfev: Some(0),
            ..defaults()
        };
        assert_eq!(
            minimize(f, [1.0, 1.0], &no_budget),
            Err(PowellError::MaxFevZero)
        );
        assert_eq!(
            minimize_with_directions(f, [1.0, 1.0], [[1.0, 0.0], [f64::NAN, 1.0]], &defaults()),
            Err(PowellError::DirectionNotFinite { index: 1 })
        );
        let message = PowellError::Xtol { value: -1.0 }.to_string();
        assert!(
            message.contains("xtol") && message.contains(">= 0"),
            "{message}"
        );
    }

    #[test]
    fn zero_dimensions_do_not_panic() {
        let r = minimize(|_: &[f64; 0]| 1.5, [], &defaults()).expect("valid start");
        assert_eq!(
            (r.f, r.nfev, r.nit, r.status),
            (1.5, 1, 1, PowellStatus::Converged)
        );
    }

    #[test]
    fn maxfev_of_one_returns_the_start() {
        let options = PowellOptions {
            maxfev: Some(1),
            ..defaults()
        };
        let r = minimize(rosenbrock::<2>, [-1.2, 1.0], &options).expect("valid start");
        assert_eq!(r.nfev, 1);
        assert_eq!(r.x, [-1.2, 1.0]);
        assert_eq!(r.f, rosenbrock(&[-1.2, 1.0]));
        assert_eq!(r.status, PowellStatus::MaxFev);
    }
}
