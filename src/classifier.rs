//! `wgrl classifier`: the success classifier a run can take its rewards from
//! (`[train.reward_classifier]`, [HIL-SERL]'s reward classifier). `train` fits one on recorded
//! episodes (demonstrations and failures), holding some episodes out, and reports its precision
//! and recall on them; `eval` scores a trained one on other episodes.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use wgrl_data::Episode;
use wgrl_engine::Backend;
use wgrl_learn::classifier::{ClassifierConfig, Scores, SuccessClassifier};
use wgrl_learn::train::devices::Devices;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Trains a classifier on episodes (`--data`, merged), holding out a share of them, and
    /// writes it with its held-out scores to `--out` (classifier.json, classifier.bpk).
    Train(TrainArgs),
    /// Scores a trained classifier on other episodes.
    Eval(EvalArgs),
}

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Recorded episodes (MCAP) of one env; give it again for more.
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// The share of episodes held out, spread evenly over the files.
    #[arg(long, default_value_t = 0.2)]
    holdout: f64,
    #[arg(long, default_value_t = 3000)]
    updates: u64,
    #[arg(long, value_delimiter = ',', default_value = "256,256")]
    hidden: Vec<usize>,
    #[arg(long, default_value_t = 0.5)]
    threshold: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// A directory `wgrl classifier train` wrote.
    #[arg(long)]
    run: PathBuf,
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// Overrides the classifier's threshold.
    #[arg(long)]
    threshold: Option<f64>,
}

pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
    }
}

/// The episodes of `paths`, which must hold one env: `(env, episodes)`.
fn read(paths: &[PathBuf]) -> Result<(String, Vec<Episode>)> {
    let (mut env, mut episodes) = (None::<String>, Vec::new());
    for p in paths {
        let d = wgrl_data::read(p).with_context(|| format!("reading {}", p.display()))?;
        match &env {
            Some(e) if wgrl_envs::parse_name(e)?.0 != wgrl_envs::parse_name(&d.info.env)?.0 => {
                bail!("{} holds env '{}', the files before it '{e}'", p.display(), d.info.env)
            }
            Some(_) => {}
            None => env = Some(d.info.env.clone()),
        }
        episodes.extend(d.episodes);
    }
    Ok((env.expect("at least one file"), episodes))
}

fn print(scores: &Scores, what: &str) {
    println!(
        "{what}: {} episodes, {} successful steps: precision {:.3} recall {:.3} per observation, \
         precision {:.3} recall {:.3} per episode",
        scores.episodes,
        scores.positives,
        scores.frame_precision,
        scores.frame_recall,
        scores.episode_precision,
        scores.episode_recall
    );
}

fn train(a: TrainArgs) -> Result<()> {
    if !(0.0..1.0).contains(&a.holdout) {
        bail!("--holdout must be in [0, 1) (got {})", a.holdout);
    }
    let (env, episodes) = read(&a.data)?;
    let od = wgrl_envs::spec(&env)?.obs_dim();
    // Episode i is held out where the golden-ratio sequence at i (offset by the seed) falls
    // below the share: an even spread over merged files, different per seed.
    let golden = 0.618_033_988_749_895_f64;
    let held = |i: usize| ((i as f64 + a.seed as f64 * 0.377) * golden).fract() < a.holdout;
    let (mut fit, mut test) = (Vec::new(), Vec::new());
    for (i, e) in episodes.into_iter().enumerate() {
        if held(i) {
            test.push(e)
        } else {
            fit.push(e)
        }
    }
    let devices = Devices::for_backend(Backend::Cpu, a.seed)?;
    devices.plain.seed(a.seed);
    let config =
        ClassifierConfig { hidden: a.hidden, updates: a.updates, threshold: a.threshold, ..Default::default() };
    let c = SuccessClassifier::train(&env, od, &fit, &config, &devices.train)?;
    let scores = (!test.is_empty()).then(|| c.score(&test, config.threshold, &devices.plain));
    c.save(&a.out, scores.as_ref())?;
    print(&c.score(&fit, config.threshold, &devices.plain), "trained on");
    match &scores {
        Some(s) => print(s, "held out"),
        None => println!("held out: no episodes (--holdout 0)"),
    }
    println!("-> {}", a.out.display());
    Ok(())
}

fn eval(a: EvalArgs) -> Result<()> {
    let (env, episodes) = read(&a.data)?;
    let od = wgrl_envs::spec(&env)?.obs_dim();
    let devices = Devices::for_backend(Backend::Cpu, 0)?;
    let c = SuccessClassifier::load(&a.run, &env, od, &devices.train)?;
    let threshold = a.threshold.unwrap_or(c.config.threshold);
    if !(threshold > 0.0 && threshold < 1.0) {
        bail!("--threshold must be in (0, 1) (got {threshold})");
    }
    print(&c.score(&episodes, threshold, &devices.plain), &format!("{env} at threshold {threshold}"));
    Ok(())
}
