//! Aggregate statistics of runs over seeds and tasks, with the definitions of the rliable paper
//! ([rliable] in docs/references.md): the interquartile mean, the optimality gap, the
//! probability of improvement, and percentile confidence intervals from a stratified bootstrap
//! (runs resampled within each task). The bootstrap draws from the engine's counter-based RNG,
//! so the same scores and seed give the same intervals.
//!
//! Scores come as `tasks`: one `Vec` of run scores per task (an env, or an env and dataset).

use wgrl_engine::rng::{hash, unit_f32};

/// Stream of the bootstrap's draws.
const STREAM_BOOTSTRAP: u32 = 0x424f_4f54; // "BOOT"

pub fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// The interquartile mean: the mean of the middle half of the scores, after cutting
/// ⌊n/4⌋ from each end of the sorted list (scipy's `trim_mean(x, 0.25)`, as rliable uses).
pub fn iqm(x: &[f64]) -> f64 {
    let mut sorted = x.to_vec();
    sorted.sort_by(f64::total_cmp);
    let cut = x.len() / 4;
    mean(&sorted[cut..x.len() - cut])
}

/// How far the scores fall short of `target` on average, each capped at it: γ − mean(min(x, γ)).
pub fn optimality_gap(x: &[f64], target: f64) -> f64 {
    target - mean(&x.iter().map(|&v| v.min(target)).collect::<Vec<_>>())
}

/// P(X > Y): for each task, the probability that a run of X scores above a run of Y (ties count
/// half; the Mann-Whitney U statistic over n·m), averaged over the tasks.
pub fn probability_of_improvement(x: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
    assert_eq!(x.len(), y.len(), "the same tasks on both sides");
    let per_task = x.iter().zip(y).map(|(xs, ys)| {
        let wins: f64 = xs
            .iter()
            .flat_map(|a| {
                ys.iter().map(move |b| {
                    if a > b {
                        1.0
                    } else if a == b {
                        0.5
                    } else {
                        0.0
                    }
                })
            })
            .sum();
        wins / (xs.len() * ys.len()) as f64
    });
    per_task.sum::<f64>() / x.len() as f64
}

/// All the tasks' scores in one list.
pub fn pooled(tasks: &[Vec<f64>]) -> Vec<f64> {
    tasks.iter().flatten().copied().collect()
}

/// A resample of every task's runs (with replacement, as many as it has), replicate `rep` of
/// group `group` (groups keep the two sides of a comparison apart).
fn resample(tasks: &[Vec<f64>], seed: u32, group: u32, rep: u32) -> Vec<Vec<f64>> {
    let mut draw = 0u32;
    tasks
        .iter()
        .enumerate()
        .map(|(t, runs)| {
            (0..runs.len())
                .map(|_| {
                    let u = unit_f32(hash(seed, STREAM_BOOTSTRAP, group.wrapping_mul(65_599) ^ t as u32, rep, draw));
                    draw += 1;
                    runs[((u as f64 * runs.len() as f64) as usize).min(runs.len() - 1)]
                })
                .collect()
        })
        .collect()
}

/// The `q`-th percentile (0..=100) with linear interpolation between order statistics (NumPy's
/// default).
pub fn percentile(x: &[f64], q: f64) -> f64 {
    let mut sorted = x.to_vec();
    sorted.sort_by(f64::total_cmp);
    let pos = q / 100.0 * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The mean of `x` (one value per seed) with its 95 % bootstrap interval, (mean, low, high): 2000
/// resamples under seed 0, so the same values give the same interval.
pub fn mean_ci(x: &[f64]) -> (f64, f64, f64) {
    let (lo, hi) = bootstrap_ci(&[x.to_vec()], |t| mean(&t[0]), 2000, 0, 0.95);
    (mean(x), lo, hi)
}

/// A confidence interval at `level` (0.95: the 2.5th and 97.5th percentiles) of `statistic` over
/// `reps` stratified bootstrap resamples of `tasks`.
pub fn bootstrap_ci(
    tasks: &[Vec<f64>],
    statistic: impl Fn(&[Vec<f64>]) -> f64,
    reps: u32,
    seed: u32,
    level: f64,
) -> (f64, f64) {
    let values: Vec<f64> = (0..reps).map(|r| statistic(&resample(tasks, seed, 0, r))).collect();
    let tail = 50.0 * (1.0 - level);
    (percentile(&values, tail), percentile(&values, 100.0 - tail))
}

/// [`bootstrap_ci`] of a statistic of two algorithms' scores on the same tasks, each side
/// resampled on its own (the probability of improvement).
pub fn bootstrap_ci_pair(
    x: &[Vec<f64>],
    y: &[Vec<f64>],
    statistic: impl Fn(&[Vec<f64>], &[Vec<f64>]) -> f64,
    reps: u32,
    seed: u32,
    level: f64,
) -> (f64, f64) {
    let values: Vec<f64> = (0..reps).map(|r| statistic(&resample(x, seed, 1, r), &resample(y, seed, 2, r))).collect();
    let tail = 50.0 * (1.0 - level);
    (percentile(&values, tail), percentile(&values, 100.0 - tail))
}
