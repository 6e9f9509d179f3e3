//! The flags that choose a robot's pipeline (its contributed maps, merge and feedback), shared by
//! `cfgslam run` and `cfgslam robot`.

use super::{CliError, Precision, RobustArgs};
use cfgslam_cli::team::AsyncOptions;
use clap::Args;
use slam2d::distributed::{Keyframes, Relinearise, association_threshold};

/// The pipeline's flags: the defaults, or `--paper`, and overrides of either.
#[derive(Args)]
pub struct PipelineArgs {
    /// Publish a new contributed map every this many steps.
    #[arg(long, default_value_t = AsyncOptions::default().condense_every)]
    condense_every: u64,
    #[command(flatten)]
    robust: RobustArgs,
    /// The paper's method: dense contributed maps linearised at each robot's optimum, the SQP
    /// merge, no feedback. The flags below change either choice.
    #[arg(long)]
    paper: bool,
    /// Keyframes in the contributed maps: none, N or auto (as for solve; default auto, with
    /// --paper none).
    #[arg(long, value_name = "none|N|auto")]
    keyframes: Option<Keyframes>,
    /// Every robot's merges detect and release wrong inter-robot associations.
    #[arg(long)]
    reject_associations: bool,
    /// After the mission, each robot re-condenses its measurements at its newest global map
    /// and publishes that version, at most this many times and while its map still moves
    /// by more than 1e-9 m (default 50; with --paper, 0). The team converges to the
    /// centralized optimum.
    #[arg(long)]
    feedback: Option<usize>,
    /// Relinearise with thresholds, as METRES,RADIANS (default 0.05,0.0015; with --paper,
    /// always): with keyframes, a robot keeps a segment's factor while the segment keeps its
    /// shape within these (its rigid motion taken out), so a new version repeats most factors
    /// of the last and travels as a delta. `never`: a segment keeps its factor while its
    /// variables and measurements stay the same (fewest bytes; the whole map may turn about the
    /// anchor by a fraction of its uncertainty). `always`: every version linearised anew at the
    /// robot's optimum.
    #[arg(long, value_name = "METRES,RADIANS|never|always", value_parser = parse_relinearise)]
    relinearise: Option<Thresholds>,
    /// A segment linearised anew keeps its previous information while its shape changed less
    /// than METRES,RADIANS since that was computed, with the right-hand side that gives the new
    /// gradient, and travels as that right-hand side (default 1,0.03; with --paper, always):
    /// feedback rounds then end at the same optimum after sending a fraction of the bytes.
    /// `never`: no threshold. `always`: every such segment takes its new information.
    #[arg(long, value_name = "METRES,RADIANS|never|always", value_parser = parse_relinearise)]
    keep_information: Option<Thresholds>,
    /// With keyframes, hold back the newest N segments of each robot's map: 1 sends a segment
    /// once it is complete, 2 once the robot has moved on past it (fewer versions, fewer bytes,
    /// later news; default 2, with --paper 0). The last version covers everything.
    #[arg(long)]
    held_segments: Option<usize>,
    /// Send every map whole, never as a delta against an older version (the paper's way).
    #[arg(long)]
    whole_maps: bool,
    /// Start each robot's optimiser from its previous version's optimum instead of from dead
    /// reckoning (default true; with --paper, false): long runs condense about twice as fast;
    /// the maps agree with a cold start's to the optimiser's stop (about 1e-7), and feedback
    /// rounds end at the centralized optimum either way.
    #[arg(long, value_name = "true|false")]
    warm_start: Option<bool>,
    /// During the mission, each version after the first solves and condenses only the
    /// measurements new since the last, the poses before them held (default true; with --paper,
    /// false): a version costs what is new, not the whole mission. Needs warm starts and held
    /// segments; the feedback rounds after the mission solve everything and end at the
    /// centralized optimum either way.
    #[arg(long, value_name = "true|false")]
    window: Option<bool>,
    /// The precision each contributed map's square-root information travels in: single (the
    /// default; with --paper, double) rounds it to 32-bit floats with the right-hand side that
    /// keeps its gradient, so it takes half the bytes and the feedback rounds end at the same
    /// map.
    #[arg(long, value_enum)]
    information: Option<Precision>,
}

impl PipelineArgs {
    /// The options these flags choose, on the defaults or on `--paper`'s.
    pub fn options(&self) -> Result<AsyncOptions, CliError> {
        let mut options = AsyncOptions {
            condense_every: self.condense_every,
            ..if self.paper { AsyncOptions::paper() } else { AsyncOptions::default() }
        };
        options.local.factors = self.robust.factor_options()?;
        if let Some(k) = self.keyframes {
            options.local.partition.keyframes = k;
        }
        if let Some(n) = self.feedback {
            options.feedback_rounds = n;
        }
        if let Some(Thresholds(r)) = self.relinearise {
            options.local.relinearise = r;
        }
        if let Some(Thresholds(r)) = self.keep_information {
            options.local.keep_information = r;
        }
        if let Some(n) = self.held_segments {
            options.local.held_segments = n;
        }
        if let Some(w) = self.warm_start {
            options.local.warm_start = w;
        }
        if let Some(p) = self.information {
            options.local.single_precision = p.single();
        }
        // Held segments need keyframes: a user who asks for dense maps gets none held.
        if options.local.partition.keyframes == Keyframes::None && self.held_segments.is_none() {
            options.local.held_segments = 0;
        }
        // Windowed versions need warm starts and held segments: without them asked for, none.
        match self.window {
            Some(w) => options.local.window = w,
            None if !options.local.warm_start || options.local.held_segments == 0 => {
                options.local.window = false
            }
            None => {}
        }
        if self.whole_maps {
            options.protocol.delta_history = 0;
        }
        if self.reject_associations {
            options.merge.reject_associations = Some(association_threshold(1e-6));
        }
        options.validate()?;
        Ok(options)
    }
}

/// The choice of `--relinearise` or `--keep-information`: thresholds, or none (`always`).
#[derive(Debug, Clone, Copy)]
struct Thresholds(Option<Relinearise>);

/// `--relinearise` and `--keep-information`: thresholds, `never`, or `always` (no thresholds).
fn parse_relinearise(text: &str) -> Result<Thresholds, slam2d::ParseError> {
    if text.trim() == "always" { Ok(Thresholds(None)) } else { text.parse().map(|r| Thresholds(Some(r))) }
}
