//! The graph in factrs 0.3: its `SE2` and `VectorVar2` variables (right retraction by its own
//! exponential), cfgslam's residuals as custom `Residual1`/`Residual2` differentiated by factrs'
//! forward-mode duals (`ForwardProp`), Gaussian noise from the square-root information, and its
//! `LevenMarquardt` with the stopping tolerances of cfgslam's.
//!
//! factrs cannot hold a variable fixed: the `FIX` pose gets a prior of information 1e12 (σ = 1 µm,
//! 1 µrad), which moves the optimum by far less than the tolerances compared; the prior is left
//! out of the cost reported.

use std::cell::Cell;
use std::collections::BTreeMap;
use std::rc::Rc;
use std::time::Instant;

use factrs::containers::{FactorBuilder, Graph as FGraph, Values};
use factrs::linalg::{Const, ForwardProp, Numeric, VectorX};
use factrs::noise::GaussianNoise;
use factrs::optimizers::{LevenMarquardt, LevenParams, OptError, OptObserver};
use factrs::residuals::{Residual1, Residual2};
use factrs::traits::Optimizer;
use factrs::variables::{SE2, VectorVar2};
use nalgebra::{Matrix2, Matrix3};

use crate::graph::{Factor, Graph, Point, Pose};
use crate::objective::{self, Whitening};
use crate::{Run, Stopping};

use factrs::assign_symbols;

assign_symbols!(X: SE2; L: VectorVar2);

fn pose<T: Numeric>(x: &SE2<T>) -> [T; 3] {
    [x.x(), x.y(), x.theta()]
}

fn point<T: Numeric>(l: &VectorVar2<T>) -> [T; 2] {
    [l.0[0], l.0[1]]
}

/// One of cfgslam's residuals on one variable as a factrs `Residual1`: its struct, and the
/// residual of `|self, x|` as an array.
macro_rules! residual1 {
    ($doc:literal $name:ident { $($field:ident: $ty:ty),* }, $v:ident: $din:literal -> $dout:literal,
     |$s:ident, $x:ident| $body:expr) => {
        #[doc = $doc]
        #[derive(Debug, Clone)]
        struct $name {
            $($field: $ty),*
        }

        #[factrs::mark]
        impl Residual1 for $name {
            type Differ = ForwardProp<Const<$din>>;
            type V1 = $v;
            type DimIn = Const<$din>;
            type DimOut = Const<$dout>;

            fn residual1<T: Numeric>(&self, $x: $v<T>) -> VectorX<T> {
                let $s = self;
                VectorX::from_row_slice(&$body)
            }
        }
    };
}

/// As `residual1!`, on two variables.
macro_rules! residual2 {
    ($doc:literal $name:ident { $($field:ident: $ty:ty),* }, ($v1:ident, $v2:ident): $din:literal -> $dout:literal,
     |$s:ident, $a:ident, $b:ident| $body:expr) => {
        #[doc = $doc]
        #[derive(Debug, Clone)]
        struct $name {
            $($field: $ty),*
        }

        #[factrs::mark]
        impl Residual2 for $name {
            type Differ = ForwardProp<Const<$din>>;
            type V1 = $v1;
            type V2 = $v2;
            type DimIn = Const<$din>;
            type DimOut = Const<$dout>;

            fn residual2<T: Numeric>(&self, $a: $v1<T>, $b: $v2<T>) -> VectorX<T> {
                let $s = self;
                VectorX::from_row_slice(&$body)
            }
        }
    };
}

residual2!("cfgslam's `Between`." BetweenCoords { z: Pose, logmap: bool }, (SE2, SE2): 6 -> 3,
    |r, a, b| objective::between(&r.z, &pose(&a), &pose(&b), r.logmap));
residual1!("cfgslam's `PosePrior`." PosePriorCoords { z: Pose, logmap: bool }, SE2: 3 -> 3,
    |r, x| objective::pose_prior(&r.z, &pose(&x), r.logmap));
residual2!("cfgslam's `BearingRange`." BearingRange { bearing: f64, range: f64 }, (SE2, VectorVar2): 5 -> 2,
    |r, x, l| objective::bearing_range(r.bearing, r.range, &pose(&x), &point(&l)));
residual2!("cfgslam's `PointDisplacement`." PointBetween { z: Point }, (VectorVar2, VectorVar2): 4 -> 2,
    |r, a, b| objective::point_between(&r.z, &point(&a), &point(&b)));
residual1!("cfgslam's `PointPrior`." PointPrior { z: Point }, VectorVar2: 2 -> 2,
    |r, a| objective::point_prior(&r.z, &point(&a)));

/// Strong prior standing in for the hard `FIX`: `x ⊖ x₀` in factrs' own tangent.
#[derive(Debug, Clone)]
struct Anchor {
    at: SE2,
}

#[factrs::mark]
impl Residual1 for Anchor {
    type Differ = ForwardProp<Const<3>>;
    type V1 = SE2;
    type DimIn = Const<3>;
    type DimOut = Const<3>;

    fn residual1<T: Numeric>(&self, x: SE2<T>) -> VectorX<T> {
        use factrs::variables::Variable;
        x.ominus(&self.at.cast())
    }
}

/// factrs' `SE2` tangent is ordered `(θ, x, y)`; cfgslam's residuals are not in a tangent, so
/// their whitening is used as it is.
fn noise3(w: &Matrix3<f64>) -> GaussianNoise<3> {
    GaussianNoise::from_matrix_sqrt_inf(*w)
}

fn noise2(w: &Matrix2<f64>) -> GaussianNoise<2> {
    GaussianNoise::from_matrix_sqrt_inf(*w)
}

fn to_se2(p: &Pose) -> SE2 {
    SE2::new(p[2], p[0], p[1])
}

/// Counts the optimiser's steps.
struct Steps(Rc<Cell<usize>>);

impl OptObserver for Steps {
    fn on_step(&self, _values: &Values, _time: i64) {
        self.0.set(self.0.get() + 1);
    }
}

/// Builds and solves `graph` with factrs.
pub fn solve(graph: &Graph, white: &Whitening, stopping: &Stopping) -> Result<Run, String> {
    let start = Instant::now();
    let mut fg = FGraph::new();
    for (k, f) in graph.factors.iter().enumerate() {
        let factor = match f {
            Factor::Between { i, j, z, .. } => {
                FactorBuilder::new2(BetweenCoords { z: *z, logmap: graph.logmap }, X(key(*i)?), X(key(*j)?))
                    .noise(noise3(&white.w[k]))
                    .build()
            }
            Factor::PosePrior { i, z, .. } => {
                FactorBuilder::new1(PosePriorCoords { z: *z, logmap: graph.logmap }, X(key(*i)?))
                    .noise(noise3(&white.w[k]))
                    .build()
            }
            Factor::BearingRange { i, j, bearing, range, .. } => FactorBuilder::new2(
                BearingRange { bearing: *bearing, range: *range },
                X(key(*i)?),
                L(key(*j)?),
            )
            .noise(noise2(&white.w2(k)))
            .build(),
            Factor::PointBetween { a, b, z, .. } => {
                FactorBuilder::new2(PointBetween { z: *z }, L(key(*a)?), L(key(*b)?))
                    .noise(noise2(&white.w2(k)))
                    .build()
            }
            Factor::PointPrior { a, z, .. } => {
                FactorBuilder::new1(PointPrior { z: *z }, L(key(*a)?)).noise(noise2(&white.w2(k))).build()
            }
        };
        fg.add_factor(factor);
    }
    if let Some(i) = graph.fixed {
        let at = to_se2(&graph.poses[&i]);
        fg.add_factor(
            FactorBuilder::new1(Anchor { at }, X(key(i)?))
                .noise(GaussianNoise::<3>::from_scalar_sigma(1e-6))
                .build(),
        );
    }
    let mut values = Values::new();
    for (i, p) in &graph.poses {
        values.insert(X(key(*i)?), to_se2(p));
    }
    for (j, p) in &graph.points {
        values.insert(L(key(*j)?), VectorVar2::new(p[0], p[1]));
    }
    let mut params = LevenParams::default();
    params.base.max_iterations = stopping.max_iterations;
    params.base.error_tol_relative = stopping.relative;
    params.base.error_tol_absolute = stopping.absolute;
    let mut opt = LevenMarquardt::new(params, fg);
    let steps = Rc::new(Cell::new(0));
    opt.observers_mut().add(Steps(steps.clone()));
    let build_seconds = start.elapsed().as_secs_f64();

    let start = Instant::now();
    let (values, converged) = match opt.optimize(values) {
        Ok(v) => (v, true),
        Err(OptError::MaxIterations(v)) => (v, false),
        Err(e) => return Err(format!("factrs stopped: {e:?}")),
    };
    let optimize_seconds = start.elapsed().as_secs_f64();

    let mut poses = BTreeMap::new();
    for i in graph.poses.keys() {
        let x: &SE2 = values.get(X(key(*i)?)).ok_or("factrs lost a pose")?;
        poses.insert(*i, [x.x(), x.y(), x.theta()]);
    }
    let mut points = BTreeMap::new();
    for j in graph.points.keys() {
        let l: &VectorVar2 = values.get(L(key(*j)?)).ok_or("factrs lost a point")?;
        points.insert(*j, [l.0[0], l.0[1]]);
    }
    Ok(Run {
        build_seconds,
        optimize_seconds,
        iterations: steps.get(),
        iteration_is: "a step of LevenMarquardt (a linearisation, with its own retries of the damping)",
        converged,
        poses,
        points,
    })
}

fn key(id: u64) -> Result<u32, String> {
    u32::try_from(id).map_err(|_| format!("id {id} does not fit factrs' 32-bit symbol index"))
}
