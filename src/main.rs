//! `wgrl`: the command-line front of the engine. One file per subcommand.

mod aggregate;
mod bench;
mod bins;
mod classifier;
mod collect;
mod copilot;
mod dataset;
mod info;
mod learner_bench;
mod policy;
mod render;
mod replay;
mod rounds;
mod soak;
mod sweep;
mod train;

use clap::{Parser, Subcommand};

// burn's CPU backend allocates and frees megabyte-sized temporaries on every op; glibc's malloc
// returns them to the kernel each time (page faults were 11 % of an RLPD profile).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "wgrl", version, about = "Batched robot-learning environments on wgpu, with a native CPU backend")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Backends and adapters found, and the one `auto` picks.
    Info(info::Args),
    /// Simulation-only throughput of an env over batch sizes, or a learner's update rate.
    Bench(bench::Args),
    /// Steps envs from given states with given actions and prints every output.
    Replay(replay::Args),
    /// Runs every env for long under random, bang-bang, zero and expert actions, checking that
    /// observations, rewards and state stay finite.
    Soak(soak::Args),
    /// Records complete episodes of a policy to an MCAP file.
    Collect(collect::Args),
    /// Renders episodes offscreen to GIF, PNG frames or MCAP images.
    Render(render::Args),
    /// Makes the standard datasets and looks into, filters, annotates, relabels, merges and
    /// exports episode datasets.
    #[command(subcommand)]
    Dataset(dataset::Command),
    /// Trains a learner (online, offline or offline-to-online) into a run directory.
    Train(train::TrainArgs),
    /// Evaluates a run's checkpoint with the deterministic policy.
    Eval(train::EvalArgs),
    /// Success by initial condition ([FBC]'s Table 1): `wgrl eval --records` files binned by
    /// initial-observation features, the partially solved bins chosen on a separate evaluation.
    Bins(bins::Args),
    /// Scores of the finished runs under a directory: scores.csv and baselines.md (per-cell
    /// statistics over seeds, IQM with bootstrap CIs, optimality gap, probability of improvement).
    Aggregate(aggregate::Args),
    /// Sweeps: a base config and axes expanded into trials, each run in its own directory,
    /// finished ones skipped and interrupted ones resumed.
    #[command(subcommand)]
    Sweep(sweep::Command),
    /// The baseline suite: a sweep file expanded, every trial run, the scores aggregated.
    #[command(subcommand)]
    Baselines(sweep::Baselines),
    /// Training in rounds (a recipe): each round's data built, a learner trained on it from the
    /// previous round's networks, its policy rolled out for the next; resumable.
    Rounds(rounds::Args),
    /// The copilot's trade-off: a simulated operator through a diffusion run's copilot at each
    /// k_sw, over seeds (success and departure from the operator, with bootstrap intervals).
    Copilot(copilot::Args),
    /// A success classifier on observations (HIL-SERL's reward classifier): trained on
    /// episodes with held-out precision and recall, or scored on others.
    #[command(subcommand)]
    Classifier(classifier::Command),
}

fn main() -> ExitCode {
    let started = std::time::Instant::now();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            let text = e.to_string();
            let first = text.lines().next().unwrap_or("bad arguments").trim_start_matches("error: ");
            eprintln!("error: {first} (see wgrl --help)");
            return ExitCode::from(2);
        }
    };
    let result = match cli.command {
        Command::Info(a) => info::run(a),
        Command::Bench(a) => bench::run(a, started),
        Command::Replay(a) => replay::run(a),
        Command::Soak(a) => soak::run(a),
        Command::Collect(a) => collect::run(a),
        Command::Render(a) => render::run(a),
        Command::Dataset(c) => dataset::run(c),
        Command::Train(a) => train::train(a),
        Command::Eval(a) => train::eval(a),
        Command::Bins(a) => bins::run(a),
        Command::Aggregate(a) => aggregate::run(a),
        Command::Sweep(c) => sweep::run(c),
        Command::Baselines(c) => sweep::baselines(c),
        Command::Rounds(a) => rounds::run(a),
        Command::Copilot(a) => copilot::run(a),
        Command::Classifier(c) => classifier::run(c),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // A cause that its error's message already ends with (an I/O error naming its
            // path, then the I/O error again) is said once.
            let mut chain: Vec<String> = Vec::new();
            for cause in e.chain().map(|c| c.to_string()) {
                if !chain.last().is_some_and(|last| last.ends_with(&cause)) {
                    chain.push(cause);
                }
            }
            eprintln!("error: {}", chain.join(": ").replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
