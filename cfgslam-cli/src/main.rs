//! `cfgslam`: multi-robot landmark SLAM with constrained factor graphs, from the command line.
//!
//! This file parses, dispatches and picks the exit code: 0 success, 1 bad input or usage, 2 the
//! solver did not reach its goal. Each command lives in `commands/`, one file each.

/// `println!` that ends the process quietly (exit 141, as a shell reports SIGPIPE) when stdout
/// is a closed pipe (`cfgslam ... | head`), instead of panicking.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout(), $($arg)*)
            && e.kind() == std::io::ErrorKind::BrokenPipe
        {
            std::process::exit(141);
        }
    }};
}

/// The solvers allocate many small blocks (a factor's Jacobians, elimination fronts); mimalloc
/// serves them faster than the system allocator (city 16 x 2000: the distributed solve spent a
/// quarter of its time in glibc's malloc and free). Built without its transparent huge pages
/// (feature `no_thp`): asking the kernel for them made every first touch of a 2 MiB region zero
/// the whole of it, a system time of 1.6 s in a 5.8 s distributed solve of city 16 x 2000.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

mod commands;
mod figure;
mod svg;

use clap::{Parser, Subcommand};
use commands::CliError;
use std::process::ExitCode;

/// A thread count: a whole number, at least 1.
fn parse_threads(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("the thread count must be a whole number of at least 1, got {s:?}")),
    }
}

/// The machine's cores, the default thread count.
fn every_core() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
}

#[derive(Parser)]
#[command(name = "cfgslam", version, about = "Fully distributed multi-robot SLAM with constrained factor graphs", long_about = None)]
struct Cli {
    /// Threads (default: every core) for the robots' condensations side by side, and for
    /// linearising and evaluating a factor graph; the results are the same bits whatever the
    /// count, and the factorisations run on one thread.
    #[arg(long, global = true, default_value_t = every_core(), value_parser = parse_threads)]
    threads: usize,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate the paper's box scenario, condense every robot's map, merge them, and compare
    /// with the centralized solution; writes an SVG of the global map.
    #[command(after_help = "Example:\n  cfgslam demo --svg demo.svg")]
    Demo(commands::demo::DemoArgs),
    /// Write a simulated scenario directory (the format of docs/FORMAT.md).
    #[command(
        after_help = "Examples:\n  cfgslam simulate box --seed 1 --out /tmp/box\n  cfgslam simulate city --robots 8 --steps 1000 --landmarks 500 --out /tmp/city"
    )]
    Simulate(commands::simulate::SimulateArgs),
    /// Solve a scenario and write the global map.
    #[command(
        after_help = "Examples:\n  cfgslam solve /tmp/box --method distributed --out map.g2o --report report.json --svg map.svg\n  cfgslam solve /tmp/box --method centralized --anchor r2 --out central.g2o"
    )]
    Solve(commands::solve::SolveArgs),
    /// The asynchronous multi-robot run: robots move, condense periodically, gossip their slots
    /// over a simulated radio network with faults, and merge; writes each robot's final global
    /// map and a JSON timeline.
    #[command(
        after_help = "Examples:\n  cfgslam run /tmp/box --out /tmp/box-run\n  cfgslam run /tmp/city --radio-range 30 --loss 0.3 --fail r1@200 --seed 7 --out /tmp/city-run"
    )]
    Run(commands::run::RunArgs),
    /// One robot of a team as one process, gossiping over zenoh: replays its robot file (or
    /// reads its measurements live on standard input), publishes sealed maps, merges what it
    /// holds, writes its map and status.
    #[command(
        after_help = "Examples:\n  cfgslam robot --team team.toml --name r1 --key r1.key --input /tmp/box/robot_r1.g2o --connect r0 --out /tmp/r1 --linger 2\n  my-driver | cfgslam robot --team team.toml --name r1 --key r1.key --stdin --connect tcp/10.0.0.5:7447 --out /tmp/r1"
    )]
    Robot(Box<commands::robot::RobotArgs>),
    /// Every robot of a scenario as its own `cfgslam robot` process on loopback (keys, team file
    /// and, with --tls, certificates made for the run), then one table of how they ended.
    #[command(
        after_help = "Examples:\n  cfgslam team /tmp/box --out /tmp/box-team\n  cfgslam team /tmp/city --topology chain --tls --out /tmp/city-team -- --paper"
    )]
    Team(commands::team::TeamArgs),
    /// A robot's ed25519 key for sealing its maps; prints the public key for the team file.
    #[command(after_help = "Example:\n  cfgslam keygen --out r0.key")]
    Keygen(commands::keygen::KeygenArgs),
    /// Convert a real data set into a scenario directory (docs/FORMAT.md).
    #[command(subcommand)]
    Import(commands::import::ImportCommand),
    /// Landmark RMSE (and base-frame error) of a map after SE(2) alignment onto the truth.
    #[command(after_help = "Example:\n  cfgslam score /tmp/box map.g2o")]
    Score(commands::score::ScoreArgs),
    /// Draw truth landmarks and true paths, maps from files (aligned onto the truth when it is
    /// present) and, with --solve, a solution computed now: its estimated paths in the global
    /// frame, base frames and 95% covariance ellipses.
    #[command(
        after_help = "Examples:\n  cfgslam plot /tmp/box map.g2o central.g2o --out maps.svg\n  cfgslam plot /tmp/box --solve distributed --out solved.svg"
    )]
    Plot(commands::plot::PlotArgs),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) if e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            let _ = e.print();
            return ExitCode::from(1);
        }
        Err(e) => {
            // A usage error: one line (clap's message up to its usage hint), exit 1 like any
            // other bad input.
            let rendered = e.to_string();
            let message: Vec<&str> =
                rendered.lines().take_while(|l| !l.trim().is_empty()).map(str::trim).collect();
            eprintln!("{}", message.join(" "));
            return ExitCode::from(1);
        }
    };
    let result =
        factorgraph::set_threads(cli.threads).map_err(|e| CliError::Input(e.to_string())).and_then(|()| {
            match cli.command {
                Command::Demo(args) => commands::demo::exec(args),
                Command::Simulate(args) => commands::simulate::exec(args),
                Command::Solve(args) => commands::solve::exec(args),
                Command::Run(args) => commands::run::exec(args),
                Command::Robot(args) => commands::robot::exec(*args),
                Command::Team(args) => commands::team::exec(args),
                Command::Keygen(args) => commands::keygen::exec(args),
                Command::Import(command) => commands::import::exec(command),
                Command::Score(args) => commands::score::exec(args),
                Command::Plot(args) => commands::plot::exec(args),
            }
        });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(CliError::Input(m)) => {
            eprintln!("error: {m}");
            ExitCode::from(1)
        }
        Err(CliError::Solver(m)) => {
            eprintln!("solver failed: {m}");
            ExitCode::from(2)
        }
    }
}
