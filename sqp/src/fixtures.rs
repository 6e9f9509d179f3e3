//! Problems with known structure for tests and benchmarks (seeded, no SLAM crate needed).
//!
//! [`merge_problem`] has the shape of the paper's Fig. 3c: robots with a dense Gaussian factor on
//! their own copies `l^r_j` of the landmarks, base frames `T^r = (x, y, θ)` (a plain vector here,
//! with the planar transform written in this module), global landmarks `l_j`, and the hard
//! constraints `R(θ_r) l_j + t_r − l^r_j = 0`; robot 0's base frame is fixed.

use crate::constraint::{ConstrainedFactorGraph, Constraint};
use crate::qp::QpProblem;
use factorgraph::{JacobianFactor, Key, LinearizedFactor, Values};
use faer::Mat;
use nalgebra::{DMatrix, DVector, Vector2, Vector3};

/// A small deterministic generator (splitmix64), so fixtures need no dependency.
#[derive(Debug, Clone)]
pub struct SplitMix(u64);

impl SplitMix {
    /// Seeded.
    pub fn new(seed: u64) -> Self {
        SplitMix(seed)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [a, b).
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.uniform()
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

fn v(i: usize) -> Key {
    Key::symbol('v', i as u64)
}

/// A random equality-constrained least-squares QP: `n` variables of dimension 2, soft unary and
/// pairwise factors (full column rank), and `constraints` hard blocks of one row over 1-2
/// variables (generically independent, `constraints < 2n`).
pub fn random_qp(seed: u64, n: usize, constraints: usize) -> QpProblem {
    let mut rng = SplitMix::new(seed);
    let mut qp = QpProblem::default();
    let mat = |rng: &mut SplitMix, r: usize, c: usize| Mat::from_fn(r, c, |_, _| rng.range(-1.0, 1.0));
    for i in 0..n {
        let a = mat(&mut rng, 3, 2);
        let b = (0..3).map(|_| rng.range(-1.0, 1.0)).collect();
        qp.objective.add(JacobianFactor::new(vec![(v(i), a)], b, vec![]).unwrap_or_else(|_| unreachable!()));
        if i + 1 < n {
            let (a1, a2) = (mat(&mut rng, 2, 2), mat(&mut rng, 2, 2));
            let b = (0..2).map(|_| rng.range(-1.0, 1.0)).collect();
            qp.objective.add(
                JacobianFactor::new(vec![(v(i), a1), (v(i + 1), a2)], b, vec![])
                    .unwrap_or_else(|_| unreachable!()),
            );
        }
    }
    for c in 0..constraints {
        let i = c % n;
        let j = (c * 7 + 3) % n;
        let blocks = if i == j {
            vec![(v(i), mat(&mut rng, 1, 2))]
        } else {
            vec![(v(i), mat(&mut rng, 1, 2)), (v(j), mat(&mut rng, 1, 2))]
        };
        let e = vec![rng.range(-1.0, 1.0)];
        qp.constraints.push(JacobianFactor::new(blocks, e, vec![true]).unwrap_or_else(|_| unreachable!()));
    }
    qp
}

/// `R(θ) l + t − l^r = 0` with `T = (x, y, θ)` as a plain 3-vector.
#[derive(Debug, Clone)]
pub struct PlanarFrameConstraint {
    keys: [Key; 3],
}

impl PlanarFrameConstraint {
    /// Over `[T, l, l^r]`.
    pub fn new(t: Key, l: Key, local: Key) -> Self {
        PlanarFrameConstraint { keys: [t, l, local] }
    }
}

impl Constraint for PlanarFrameConstraint {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn dim(&self) -> usize {
        2
    }
    fn evaluate(
        &self,
        values: &Values,
        jacobians: bool,
    ) -> factorgraph::Result<(DVector<f64>, Vec<DMatrix<f64>>)> {
        let t: &Vector3<f64> = values.get(self.keys[0])?;
        let l: &Vector2<f64> = values.get(self.keys[1])?;
        let lr: &Vector2<f64> = values.get(self.keys[2])?;
        let (s, c) = t.z.sin_cos();
        let rl = Vector2::new(c * l.x - s * l.y, s * l.x + c * l.y);
        let value = rl + Vector2::new(t.x, t.y) - lr;
        let jac = if jacobians {
            vec![
                DMatrix::from_row_slice(2, 3, &[1.0, 0.0, -rl.y, 0.0, 1.0, rl.x]),
                DMatrix::from_row_slice(2, 2, &[c, -s, s, c]),
                -DMatrix::identity(2, 2),
            ]
        } else {
            vec![]
        };
        Ok((DVector::from_column_slice(value.as_slice()), jac))
    }
}

/// Key of robot `r`'s base frame.
pub fn base_key(r: usize) -> Key {
    Key::labeled('t', (r + 1) as u8, 0)
}

/// Key of global landmark `j`.
pub fn landmark_key(j: usize) -> Key {
    Key::symbol('l', j as u64)
}

/// Key of robot `r`'s copy of landmark `j`.
pub fn local_key(r: usize, j: usize) -> Key {
    Key::labeled('l', (r + 1) as u8, j as u64)
}

/// A Fig. 3c-shaped merge: `robots` robots (at most 200), `landmarks` landmarks on a ring, each
/// robot seeing a contiguous arc of `per_robot` of them (arcs overlap), a dense factor per robot
/// with sigma about 0.05, and noisy initial base frames. Returns the problem, initial values and
/// the true landmark positions.
pub fn merge_problem(
    seed: u64,
    robots: usize,
    landmarks: usize,
    per_robot: usize,
) -> (ConstrainedFactorGraph, Values, Vec<Vector2<f64>>) {
    let mut rng = SplitMix::new(seed);
    let truth: Vec<Vector2<f64>> = (0..landmarks)
        .map(|j| {
            let a = 2.0 * std::f64::consts::PI * j as f64 / landmarks as f64;
            Vector2::new(20.0 * a.cos() + rng.range(-1.0, 1.0), 20.0 * a.sin() + rng.range(-1.0, 1.0))
        })
        .collect();
    let mut problem = ConstrainedFactorGraph::new();
    let mut values = Values::new();
    problem.fixed.insert(base_key(0));
    let frame = |t: &Vector3<f64>, l: &Vector2<f64>| {
        let (s, c) = t.z.sin_cos();
        Vector2::new(c * l.x - s * l.y + t.x, s * l.x + c * l.y + t.y)
    };
    for r in 0..robots {
        let t_true = if r == 0 {
            Vector3::zeros()
        } else {
            Vector3::new(rng.range(-5.0, 5.0), rng.range(-5.0, 5.0), rng.range(-3.0, 3.0))
        };
        let t_init = if r == 0 {
            t_true
        } else {
            t_true + Vector3::new(0.3 * rng.normal(), 0.3 * rng.normal(), 0.05 * rng.normal())
        };
        values.insert(base_key(r), t_init);
        let start = (r * landmarks / robots.max(1)) % landmarks;
        let seen: Vec<usize> = (0..per_robot.min(landmarks)).map(|k| (start + k) % landmarks).collect();
        // Dense square-root information: upper triangular, about 1/0.05 on the diagonal.
        let m = 2 * seen.len();
        let rmat = Mat::from_fn(m, m, |i, j| {
            if i == j {
                20.0
            } else if j > i {
                2.0 * (rng.uniform() - 0.5)
            } else {
                0.0
            }
        });
        let mut point = Values::new();
        let mut blocks = Vec::new();
        for (k, &j) in seen.iter().enumerate() {
            let local = frame(&t_true, &truth[j]) + Vector2::new(0.05 * rng.normal(), 0.05 * rng.normal());
            point.insert(local_key(r, j), local);
            values.insert(local_key(r, j), local);
            if !values.contains(landmark_key(j)) {
                // Initialise the global landmark through the noisy base frame.
                let ti = t_init;
                let (s, c) = ti.z.sin_cos();
                let d = local - Vector2::new(ti.x, ti.y);
                values.insert(landmark_key(j), Vector2::new(c * d.x + s * d.y, -s * d.x + c * d.y));
            }
            blocks.push((local_key(r, j), rmat.as_ref().get(.., 2 * k..2 * k + 2).to_owned()));
            problem.add_constraint(PlanarFrameConstraint::new(base_key(r), landmark_key(j), local_key(r, j)));
        }
        let d: Vec<f64> = (0..m).map(|_| 0.0).collect();
        let jf = JacobianFactor::new(blocks, d, vec![]).unwrap_or_else(|_| unreachable!());
        problem.soft.add(LinearizedFactor::new(jf, &point).unwrap_or_else(|_| unreachable!()));
    }
    (problem, values, truth)
}
