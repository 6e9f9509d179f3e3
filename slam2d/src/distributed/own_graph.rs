//! A robot's own factor graph, built once and kept by its condensations for the feedback rounds
//! that linearise it again.

use crate::error::Result;
use crate::format::{RobotFile, RobotMeasurement};
use crate::graph::{FactorOptions, local_graph, pose_key};
use factorgraph::{GaussianFactorGraph, Key, NonlinearFactorGraph, Values};
use std::sync::{Arc, Mutex};

/// The graph [`local_graph`] builds for a robot with some factor options, and what it was built
/// from: its factors depend on the robot's measurements, its `FIX` pose and the options only,
/// so a later round that has the same three takes it again.
#[derive(Debug)]
pub(crate) struct OwnGraph {
    /// The robot's factors in its own frame.
    pub(crate) graph: NonlinearFactorGraph,
    /// Its held `FIX` pose.
    pub(crate) fix: Key,
    fix_id: u64,
    measurements: Vec<RobotMeasurement>,
    options: FactorOptions,
    /// The last linearisation's storage, which the next one reuses (a round relinearises the
    /// same factors).
    linear: Mutex<GaussianFactorGraph>,
}

impl OwnGraph {
    /// `cached` if it was built from `robot`'s measurements and `FIX` pose with `options`, else
    /// the graph built anew.
    ///
    /// # Errors
    /// As [`local_graph`].
    pub(crate) fn of(
        robot: &RobotFile,
        options: &FactorOptions,
        cached: Option<&Arc<OwnGraph>>,
    ) -> Result<Arc<OwnGraph>> {
        if let Some(c) = cached
            && c.fix_id == robot.fix
            && c.options == *options
            && c.measurements == robot.measurements
        {
            return Ok(Arc::clone(c));
        }
        Self::built(robot, options, local_graph(robot, options)?.0)
    }

    /// `graph`, which [`local_graph`] built from `robot` with `options`, kept.
    ///
    /// # Errors
    /// An invalid `FIX` pose id.
    pub(crate) fn built(
        robot: &RobotFile,
        options: &FactorOptions,
        graph: NonlinearFactorGraph,
    ) -> Result<Arc<OwnGraph>> {
        Ok(Arc::new(OwnGraph {
            graph,
            fix: pose_key(0, robot.fix)?,
            fix_id: robot.fix,
            measurements: robot.measurements.clone(),
            options: *options,
            linear: Mutex::new(GaussianFactorGraph::new()),
        }))
    }

    /// `f` of the graph linearised at `point` with the `FIX` pose held: the same graph as
    /// [`NonlinearFactorGraph::linearize`] gives, in the storage of the last linearisation
    /// (afresh if another thread holds it).
    ///
    /// # Errors
    /// Linearisation errors, and `f`'s.
    pub(crate) fn linearized<T>(
        &self,
        point: &Values,
        f: impl FnOnce(&GaussianFactorGraph) -> Result<T>,
    ) -> Result<T> {
        let fixed = [self.fix].into();
        match self.linear.try_lock() {
            Ok(mut linear) => {
                self.graph.linearize_into(point, &fixed, &mut linear)?;
                f(&linear)
            }
            Err(_) => f(&self.graph.linearize(point, &fixed)?),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distributed::{Condensation, LocalOptions, recondense};
    use crate::format::GlobalMap;
    use factorgraph::RobustKernel;

    #[test]
    fn a_condensation_keeps_its_graph_for_the_same_data_and_options_only() {
        let (robot, c) = crate::distributed::refit::tests::sparse_box();
        let kept = c.own_graph.as_ref().expect("a condensation without GNC keeps its graph");
        assert_eq!(kept.graph.len(), robot.measurements.len());
        let options = FactorOptions::default();
        assert!(Arc::ptr_eq(&OwnGraph::of(&robot, &options, Some(kept)).unwrap(), kept));

        let mut fewer = robot.clone();
        fewer.measurements.pop();
        let rebuilt = OwnGraph::of(&fewer, &options, Some(kept)).unwrap();
        assert!(!Arc::ptr_eq(&rebuilt, kept));
        assert_eq!(rebuilt.graph.len(), fewer.measurements.len());

        let robust = FactorOptions { robust: Some(RobustKernel::Huber { k: 1.0 }), ..options };
        assert!(!Arc::ptr_eq(&OwnGraph::of(&robot, &robust, Some(kept)).unwrap(), kept));
    }

    #[test]
    fn a_feedback_round_linearises_the_graph_the_condensation_kept() {
        let (robot, c) = crate::distributed::refit::tests::sparse_box();
        let mut global = GlobalMap::default();
        global.bases.insert(robot.name.clone(), crate::geometry::Pose2::identity());
        let mut options = LocalOptions::default();
        options.partition.keyframes = crate::distributed::Keyframes::Every(10);
        let next = recondense(&robot, &c, &global, 2, &options).unwrap();
        let (kept, again) = (c.own_graph.as_ref().unwrap(), next.own_graph.as_ref().unwrap());
        assert!(Arc::ptr_eq(kept, again));
        // The same round from a condensation that kept nothing: the same map, bit for bit.
        let bare = Condensation { own_graph: None, ..c.clone() };
        let fresh = recondense(&robot, &bare, &global, 2, &options).unwrap();
        assert_eq!(fresh.map, next.map);
        assert_eq!(fresh.local_error.to_bits(), next.local_error.to_bits());
    }

    #[test]
    fn a_linearisation_into_the_kept_storage_is_a_fresh_one() {
        let (_, c) = crate::distributed::refit::tests::sparse_box();
        let own = c.own_graph.as_ref().unwrap();
        let fixed = [own.fix].into();
        let mut moved = c.point.clone();
        let step: Vec<(Key, Vec<f64>)> =
            moved.keys().map(|k| (k, vec![0.01; moved.dim(k).unwrap()])).collect();
        moved = moved.retract(&step.into_iter().collect()).unwrap();
        for at in [&c.point, &moved, &c.point] {
            let kept = own.linearized(at, |linear| Ok(linear.clone())).unwrap();
            assert_eq!(kept, own.graph.linearize(at, &fixed).unwrap());
        }
        // Held elsewhere, the storage is passed by: the graph is linearised afresh.
        let _held = own.linear.lock().unwrap();
        let fresh = own.linearized(&moved, |linear| Ok(linear.clone())).unwrap();
        assert_eq!(fresh, own.graph.linearize(&moved, &fixed).unwrap());
    }
}
