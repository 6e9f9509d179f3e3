//! `cfgslam plot`: the truth, maps from files and optionally a solution computed now, as an SVG.

use super::solve::Method;
use super::{CliError, read_file, write_file};
use crate::figure::{LabeledMap, figure_for};
use clap::Args;
use slam2d::format::{parse_map, parse_map_covariances};
use slam2d::{CentralizedOptions, DistributedOptions, Scenario, solve_centralized, solve_distributed};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Arguments of `cfgslam plot`.
#[derive(Args)]
pub struct PlotArgs {
    /// Scenario directory.
    dir: PathBuf,
    /// Maps to draw (aligned onto the truth when it is present), with the 95% ellipses of their
    /// `# covariance` lines.
    maps: Vec<PathBuf>,
    /// Also solve the scenario with this method and draw its paths, base frames and ellipses.
    #[arg(long, value_enum)]
    solve: Option<Method>,
    /// The picture's title (default: the scenario directory).
    #[arg(long)]
    title: Option<String>,
    /// The SVG to write.
    #[arg(long)]
    out: PathBuf,
}

/// Draws the picture.
pub fn exec(args: PlotArgs) -> Result<(), CliError> {
    let (dir, maps, solve, title, out) =
        (args.dir.as_path(), &args.maps, args.solve, args.title.as_deref(), args.out.as_path());
    let scenario = Scenario::load(dir)?;
    let mut loaded = Vec::new();
    match solve {
        Some(Method::Distributed) => {
            let d = solve_distributed(&scenario, &super::on_threads(DistributedOptions::default()))?;
            let trajectories = d.trajectories();
            loaded.push(LabeledMap {
                label: "distributed (solved now), 95% ellipses".into(),
                map: d.merged.map,
                covariances: d.merged.covariances,
                trajectories,
            });
        }
        Some(Method::Centralized) => {
            let c = solve_centralized(
                &scenario,
                &CentralizedOptions { covariance_limit: 600, ..Default::default() },
            )?;
            loaded.push(LabeledMap {
                label: "centralized (solved now), 95% ellipses".into(),
                map: c.map,
                covariances: c.covariances,
                trajectories: c.trajectories,
            });
        }
        None => {}
    }
    for m in maps {
        let text = read_file(m)?;
        loaded.push(LabeledMap {
            label: m.file_stem().map_or_else(|| m.display().to_string(), |f| f.to_string_lossy().to_string()),
            map: parse_map(m, &text)?,
            covariances: parse_map_covariances(m, &text)?,
            trajectories: BTreeMap::new(),
        });
    }
    let fig =
        figure_for(&scenario, &title.map_or_else(|| dir.display().to_string(), str::to_string), &loaded);
    write_file(out, &fig.render())?;
    say!("wrote {}", out.display());
    Ok(())
}
