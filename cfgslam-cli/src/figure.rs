//! What `demo`, `solve --svg` and `plot` draw: the truth, maps aligned onto it, paths, base frames
//! and ellipses, as an SVG [`Figure`].

use crate::svg::{self, Figure};
use slam2d::Scenario;
use slam2d::format::GlobalMap;
use slam2d::score::aligned_error;
use slam2d::sim::tracking_occluders;
use std::collections::BTreeMap;

/// Estimated trajectories per robot, in a map's frame.
pub type Trajectories = BTreeMap<String, BTreeMap<u64, slam2d::Pose2>>;

/// A map to draw: its label, landmarks and base frames, landmark covariances, and estimated
/// trajectories.
pub struct LabeledMap {
    /// The legend entry.
    pub label: String,
    /// Landmarks and base frames.
    pub map: GlobalMap,
    /// Landmark covariances (drawn as 95% ellipses).
    pub covariances: BTreeMap<u64, nalgebra::Matrix2<f64>>,
    /// Estimated trajectories.
    pub trajectories: Trajectories,
}

/// The picture of `scenario` (truth, true paths) with `maps` over it, each aligned onto the
/// truth when there is one.
pub fn figure_for(scenario: &Scenario, title: &str, maps: &[LabeledMap]) -> Figure {
    let mut fig = Figure { title: title.to_string(), ..Figure::default() };
    let truth = scenario.truth_landmarks.clone().unwrap_or_default();
    fig.truth = truth.values().copied().collect();
    for (i, r) in scenario.robots.iter().enumerate() {
        if let Some(t) = scenario.truth_poses.get(&r.name)
            && t.len() > 1
        {
            fig.trajectories.push((
                format!("{} (true path)", r.name),
                i,
                t.values().map(|p| p.translation()).collect(),
            ));
        }
    }
    if scenario.shared.is_some() {
        fig.boxes = tracking_occluders();
    }
    for (mi, LabeledMap { label: name, map, covariances, trajectories }) in maps.iter().enumerate() {
        // Align onto the truth when there is one, so that maps in other frames overlay.
        let a = aligned_error(&map.landmarks, &truth)
            .map(|s| s.alignment)
            .unwrap_or_else(slam2d::Pose2::identity);
        let rot = a.rotation();
        let pts: Vec<svg::MarkedPoint> = map
            .landmarks
            .iter()
            .map(|(j, p)| (a.transform_from(p), covariances.get(j).map(|c| rot * c * rot.transpose())))
            .collect();
        fig.maps.push((name.clone(), mi, pts));
        if mi == 0 {
            for (bi, (robot, b)) in map.bases.iter().enumerate() {
                fig.bases.push((robot.clone(), bi, a.compose(b)));
            }
            for (robot, traj) in trajectories.iter().filter(|(_, t)| t.len() > 1) {
                let index = scenario.robots.iter().position(|r| &r.name == robot).unwrap_or(0);
                let pts = traj.values().map(|x| a.transform_from(&x.translation())).collect();
                fig.estimated.push((format!("{robot} (estimated path)"), index, pts));
            }
        }
    }
    fig
}
