//! The symbolic part of sequential elimination, computed once and reused.

use super::FrontFactorization;
use super::front::{FrontWorkspace, Layout, eliminate_front};
use crate::linear::{BayesNet, GaussianFactorGraph, JacobianFactor};
use crate::ordering::Ordering;
use crate::{FactorGraphError, Key, Result};
use std::collections::{BTreeSet, HashMap};

/// Group keys into one elimination step while the separator is at least this wide ...
const SUPERNODE_MIN_SEPARATOR: usize = 12;
/// ... and the group's frontal dimension below this. (With the blocked QR, 12 and 24 beat the
/// 24 and 48 of the column-by-column path by 5-8% on simulated cities.)
const SUPERNODE_MAX_DIM: usize = 24;

/// Which factors meet in which elimination step, for one graph structure and ordering.
///
/// Eliminating along an ordering is a symbolic part (the steps: which keys are eliminated
/// together, which factors, given and produced, each step takes) and a numeric part (the QR and
/// direct elimination of each step). The symbolic part depends only on the graph's keys, so a
/// plan made once serves every graph of the same structure, such as Levenberg-Marquardt's
/// relinearisations; it also owns the numeric part's buffers, so that each elimination
/// allocates only the Bayes net it returns.
///
/// ```
/// use factorgraph::{EliminationPlan, GaussianFactorGraph, JacobianFactor, Key, Ordering};
/// use faer::mat;
///
/// let (x, y) = (Key::symbol('x', 0), Key::symbol('x', 1));
/// let mut graph = GaussianFactorGraph::new();
/// graph.add(JacobianFactor::new(vec![(x, mat![[1.0]])], vec![1.0], vec![])?);
/// graph.add(JacobianFactor::new(vec![(x, mat![[-1.0]]), (y, mat![[1.0]])], vec![2.0], vec![])?);
/// let mut plan = EliminationPlan::new(&graph, &Ordering::new(vec![x, y])?)?;
/// let solution = plan.eliminate(&graph, 0.0)?.back_substitute()?;
/// assert!((solution.get(y).unwrap()[0] - 3.0).abs() < 1e-12);
/// # Ok::<(), factorgraph::FactorGraphError>(())
/// ```
#[derive(Debug)]
pub struct EliminationPlan {
    /// The keys of the graph's factors, flattened (`factor_ends[i]` ends factor `i`'s).
    factor_keys: Vec<Key>,
    factor_ends: Vec<usize>,
    dims: HashMap<Key, usize>,
    /// Position of each eliminated key in the order.
    rank: HashMap<Key, usize>,
    /// Step `s` eliminates `frontals[frontal_ends[s-1]..frontal_ends[s]]` from the factors in
    /// the slots `inputs[input_ends[s-1]..input_ends[s]]`. Slots `0..n` are the graph's factors;
    /// slot `n + s` is the factor step `s` produces.
    frontals: Vec<Key>,
    frontal_ends: Vec<usize>,
    inputs: Vec<usize>,
    input_ends: Vec<usize>,
    /// The slots no step takes: what a partial elimination leaves.
    remaining: Vec<usize>,
    workspace: FrontWorkspace,
    /// How the steps without hard rows factor their systems.
    factorization: FrontFactorization,
    /// See [`EliminationPlan::discarded`].
    discarded: Option<f64>,
}

impl EliminationPlan {
    /// The plan to eliminate every key of `graph` along `ordering`.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidOrdering`] if the ordering and the graph's keys differ;
    /// [`FactorGraphError::DimensionMismatch`] if the factors disagree on a key's width.
    pub fn new(graph: &GaussianFactorGraph, ordering: &Ordering) -> Result<Self> {
        let dims = graph.dims()?;
        if ordering.len() != dims.len() || ordering.keys().iter().any(|k| !dims.contains_key(k)) {
            return Err(FactorGraphError::InvalidOrdering(format!(
                "the ordering has {} keys, the graph {}; they must be the same set",
                ordering.len(),
                dims.len()
            )));
        }
        Self::build(graph, ordering.keys(), dims.into_iter().collect())
    }

    /// The plan to eliminate `keys` from `graph` (in an AMD order of their sub-graph), leaving
    /// the exact joint density on the other keys.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] for a key not in the graph; as [`EliminationPlan::new`].
    pub fn partial(graph: &GaussianFactorGraph, keys: &[Key]) -> Result<Self> {
        let dims = graph.dims()?;
        if let Some(k) = keys.iter().find(|k| !dims.contains_key(k)) {
            return Err(FactorGraphError::KeyNotFound(*k));
        }
        let eliminated: BTreeSet<Key> = keys.iter().copied().collect();
        let kept: Vec<Key> = dims.keys().copied().filter(|k| !eliminated.contains(k)).collect();
        let ordering = Ordering::amd_constrained_last(graph, &kept)?;
        let order = &ordering.keys()[..ordering.len() - kept.len()];
        Self::build(graph, order, dims.into_iter().collect())
    }

    fn build(graph: &GaussianFactorGraph, order: &[Key], dims: HashMap<Key, usize>) -> Result<Self> {
        let factors = graph.factors();
        let n = factors.len();
        let mut factor_keys = Vec::new();
        let mut factor_ends = Vec::with_capacity(n);
        let mut involved: HashMap<Key, Vec<usize>> = HashMap::new();
        for (i, f) in factors.iter().enumerate() {
            factor_keys.extend_from_slice(f.keys());
            factor_ends.push(factor_keys.len());
            for k in f.keys() {
                involved.entry(*k).or_default().push(i);
            }
        }
        // The keys of the factors the steps produce (slot n + s: step s's).
        let mut produced_keys: Vec<Vec<Key>> = Vec::new();
        let mut taken = vec![false; n];
        let mut plan = EliminationPlan {
            factor_keys,
            factor_ends,
            rank: order.iter().enumerate().map(|(i, k)| (*k, i)).collect(),
            dims,
            frontals: Vec::new(),
            frontal_ends: Vec::new(),
            inputs: Vec::new(),
            input_ends: Vec::new(),
            remaining: Vec::new(),
            workspace: FrontWorkspace::default(),
            factorization: FrontFactorization::Qr,
            discarded: None,
        };
        let take = |key: Key,
                    involved: &mut HashMap<Key, Vec<usize>>,
                    ids: &mut Vec<usize>,
                    taken: &mut Vec<bool>| {
            for i in involved.remove(&key).unwrap_or_default() {
                if !taken[i] {
                    taken[i] = true;
                    ids.push(i);
                }
            }
        };
        let mut pos = 0;
        let mut separator: Vec<Key> = Vec::new();
        // The step in which a key was last put in `separator` (so that each goes in once).
        let mut in_separator: HashMap<Key, usize> = HashMap::new();
        let mut stamp = 0;
        while pos < order.len() {
            let key = order[pos];
            let mut ids = Vec::new();
            take(key, &mut involved, &mut ids, &mut taken);
            if ids.is_empty() {
                return Err(FactorGraphError::RankDeficient { near: key });
            }
            // Supernode: while the separator is wide, eliminate the next keys of the order that
            // lie in it together with this one, so that the wide dense block is stacked once
            // per group rather than once per key. (Joint elimination of any set of keys with all
            // their factors is exact; the grouping only changes the cost.)
            let first = plan.frontals.len();
            plan.frontals.push(key);
            let mut frontal_dim = plan.dims[&key];
            loop {
                let frontals = &plan.frontals[first..];
                separator.clear();
                stamp += 1;
                for &i in &ids {
                    let keys = if i < n { factors[i].keys() } else { &produced_keys[i - n] };
                    for k in keys {
                        if !frontals.contains(k) && in_separator.insert(*k, stamp) != Some(stamp) {
                            separator.push(*k);
                        }
                    }
                }
                let next = pos + frontals.len();
                if next >= order.len() || frontal_dim >= SUPERNODE_MAX_DIM {
                    break;
                }
                let sep_dim: usize = separator.iter().map(|k| plan.dims[k]).sum();
                if sep_dim < SUPERNODE_MIN_SEPARATOR || !separator.contains(&order[next]) {
                    break;
                }
                take(order[next], &mut involved, &mut ids, &mut taken);
                plan.frontals.push(order[next]);
                frontal_dim += plan.dims[&order[next]];
            }
            pos += plan.frontals.len() - first;
            plan.frontal_ends.push(plan.frontals.len());
            plan.inputs.extend_from_slice(&ids);
            plan.input_ends.push(plan.inputs.len());
            // The step's new factor lives on the separator.
            let id = n + produced_keys.len();
            for k in &separator {
                involved.entry(*k).or_default().push(id);
            }
            produced_keys.push(separator.clone());
            taken.push(separator.is_empty());
        }
        plan.remaining = (0..taken.len()).filter(|&i| !taken[i]).collect();
        Ok(plan)
    }

    /// The plan, its steps without hard rows factored by `factorization` (the default: QR).
    pub fn with_factorization(mut self, factorization: FrontFactorization) -> Self {
        self.factorization = factorization;
        self
    }

    /// Whether `graph` has the structure this plan was made for (the same factors' keys in the
    /// same order).
    pub fn fits(&self, graph: &GaussianFactorGraph) -> bool {
        let factors = graph.factors();
        factors.len() == self.factor_ends.len()
            && factors.iter().enumerate().all(|(i, f)| {
                let start = if i == 0 { 0 } else { self.factor_ends[i - 1] };
                f.keys() == &self.factor_keys[start..self.factor_ends[i]]
            })
    }

    /// Eliminates the planned keys of `graph` (which must [fit](Self::fits) the plan), with the
    /// Levenberg-Marquardt damping `λ ‖δ‖²` on every eliminated variable when `damping > 0`.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidOrdering`] if the graph does not fit the plan; the errors of
    /// [`crate::eliminate`].
    pub fn eliminate(&mut self, graph: &GaussianFactorGraph, damping: f64) -> Result<BayesNet> {
        Ok(self.run(graph, damping)?.0)
    }

    /// The squared norm of the rows the last elimination left out: for a whole elimination,
    /// `min ‖A x − b‖² (+ damping ‖x‖²)` over the soft rows, the least-squares residual at the
    /// solution of the Bayes net; for a partial one, that of the eliminated part (the remaining
    /// graph holds the rest). `None` before any elimination, after a failed one, or when a step
    /// had hard rows (direct elimination does not track it).
    pub fn discarded(&self) -> Option<f64> {
        self.discarded
    }

    /// A partial elimination (see [`EliminationPlan::partial`]): the Bayes net over the
    /// eliminated keys and the remaining graph on the others.
    ///
    /// # Errors
    /// As [`EliminationPlan::eliminate`].
    pub fn eliminate_partial(
        &mut self,
        graph: &GaussianFactorGraph,
    ) -> Result<(BayesNet, GaussianFactorGraph)> {
        let (net, mut generated) = self.run(graph, 0.0)?;
        let n = graph.len();
        let mut rest = GaussianFactorGraph::new();
        for &slot in &self.remaining {
            if slot < n {
                rest.add(graph.factors()[slot].clone());
            } else if let Some(f) = generated[slot - n].take() {
                rest.add(f);
            }
        }
        Ok((net, rest))
    }

    /// The numeric elimination: the Bayes net and the factor each step produced.
    fn run(
        &mut self,
        graph: &GaussianFactorGraph,
        damping: f64,
    ) -> Result<(BayesNet, Vec<Option<JacobianFactor>>)> {
        if !self.fits(graph) {
            return Err(FactorGraphError::InvalidOrdering(
                "the graph's structure is not the one the elimination plan was made for".into(),
            ));
        }
        let originals = graph.factors();
        let n = originals.len();
        let layout = Layout { dims: Some(&self.dims), rank: Some(&self.rank) };
        let mut net = BayesNet { conditionals: Vec::with_capacity(self.frontal_ends.len()) };
        let mut generated: Vec<Option<JacobianFactor>> = Vec::with_capacity(self.frontal_ends.len());
        let mut owned: Vec<JacobianFactor> = Vec::new();
        self.discarded = None;
        let mut discarded = Some(0.0);
        let (mut frontal_start, mut input_start) = (0, 0);
        for (&frontal_end, &input_end) in self.frontal_ends.iter().zip(&self.input_ends) {
            let frontals = &self.frontals[frontal_start..frontal_end];
            let inputs = &self.inputs[input_start..input_end];
            owned.clear();
            owned.extend(inputs.iter().filter(|&&i| i >= n).filter_map(|&i| generated[i - n].take()));
            // The inputs in plan order. A step's factor that vanished (no rows left) is missing
            // from `owned`: the next ones move up one place, and each is still taken once.
            let mut from_steps = owned.iter();
            let refs: Vec<&JacobianFactor> = inputs
                .iter()
                .filter_map(|&i| if i < n { Some(&originals[i]) } else { from_steps.next() })
                .collect();
            if refs.is_empty() && damping <= 0.0 {
                return Err(FactorGraphError::RankDeficient { near: frontals[0] });
            }
            let (conditional, new_factor) =
                eliminate_front(&mut self.workspace, &refs, frontals, &layout, damping, self.factorization)?;
            net.conditionals.push(conditional);
            generated.push(new_factor);
            discarded = discarded.zip(self.workspace.discarded).map(|(a, b)| a + b);
            frontal_start = frontal_end;
            input_start = input_end;
        }
        self.discarded = discarded;
        Ok((net, generated))
    }
}
