//! `wgrl bins`: success by initial condition, as the filtered-BC paper's Table 1 reports it
//! ([FBC]: overall success, and success on the "partially solved" start conditions, those a
//! baseline neither always nor never solves, with how many of them improved).
//!
//! Episodes (`wgrl eval --records` files) are binned by their initial observation: quantile
//! bins of each named feature, a grid where several are named. The bins and the partially
//! solved subset are chosen on a separate evaluation (`--select`, another seed): chosen on the
//! baseline's own episodes, the subset would be the bins where it was unlucky, and their
//! regression to the mean would look like improvement.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// The env the records are of (names the observation features).
    #[arg(long)]
    env: String,
    /// Initial-observation features to bin by, comma-separated (`cube_x,cube_y`).
    #[arg(long, value_delimiter = ',', required = true)]
    by: Vec<String>,
    /// Quantile bins per feature.
    #[arg(long, default_value_t = 5)]
    bins: usize,
    /// The evaluation that chooses the bins and the partially solved subset (another seed).
    #[arg(long)]
    select: PathBuf,
    /// The baseline's evaluation.
    #[arg(long)]
    base: PathBuf,
    /// The fine-tuned policy's evaluation (the same initial states as the baseline's).
    #[arg(long)]
    new: PathBuf,
}

/// One episode of a records file: its success and initial observation.
struct Episode {
    success: bool,
    initial_obs: Vec<f32>,
}

fn read(path: &Path, od: usize) -> Result<Vec<Episode>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let at = || format!("{} line {}", path.display(), k + 1);
        let v: serde_json::Value = serde_json::from_str(line).with_context(at)?;
        let success = v["success"].as_bool().with_context(|| format!("{}: no boolean 'success'", at()))?;
        let initial_obs: Vec<f32> = v["initial_obs"]
            .as_array()
            .with_context(|| format!("{}: no 'initial_obs' (write it with wgrl eval --records)", at()))?
            .iter()
            .map(|x| x.as_f64().map(|x| x as f32))
            .collect::<Option<_>>()
            .with_context(|| format!("{}: 'initial_obs' holds a non-number", at()))?;
        if initial_obs.len() != od {
            bail!("{}: {} initial observations, the env has {od}", at(), initial_obs.len());
        }
        out.push(Episode { success, initial_obs });
    }
    if out.is_empty() {
        bail!("{}: no episodes", path.display());
    }
    Ok(out)
}

/// Per feature, the inner quantile edges (`bins − 1` of them) of the selection's values.
fn edges(select: &[Episode], columns: &[usize], bins: usize) -> Vec<Vec<f32>> {
    columns
        .iter()
        .map(|&c| {
            let mut v: Vec<f32> = select.iter().map(|e| e.initial_obs[c]).collect();
            v.sort_by(f32::total_cmp);
            (1..bins).map(|q| v[(q * v.len() / bins).min(v.len() - 1)]).collect()
        })
        .collect()
}

/// The grid cell of an episode: each feature's bin (edges it is at or above), row-major.
fn cell(e: &Episode, columns: &[usize], edges: &[Vec<f32>], bins: usize) -> usize {
    columns
        .iter()
        .zip(edges)
        .fold(0, |acc, (&c, cuts)| acc * bins + cuts.iter().filter(|&&x| e.initial_obs[c] >= x).count())
}

/// Per cell, (successes, episodes).
fn tally(episodes: &[Episode], columns: &[usize], edges: &[Vec<f32>], bins: usize) -> Vec<(usize, usize)> {
    let mut t = vec![(0, 0); bins.pow(columns.len() as u32)];
    for e in episodes {
        let c = &mut t[cell(e, columns, edges, bins)];
        *c = (c.0 + e.success as usize, c.1 + 1);
    }
    t
}

/// The table's numbers: overall success of base and new, the subset's cells, its success
/// under each, and the cells new improved on.
#[derive(Debug, PartialEq)]
pub struct BinReport {
    pub episodes: (usize, usize),
    pub overall: (f64, f64),
    pub cells: usize,
    pub subset: Vec<usize>,
    pub subset_success: (f64, f64),
    pub improved: usize,
    pub regressed: usize,
}

fn report(select: &[Episode], base: &[Episode], new: &[Episode], columns: &[usize], bins: usize) -> BinReport {
    let cuts = edges(select, columns, bins);
    let (s, b, n) =
        (tally(select, columns, &cuts, bins), tally(base, columns, &cuts, bins), tally(new, columns, &cuts, bins));
    let rate = |(k, of): (usize, usize)| k as f64 / of.max(1) as f64;
    let overall = |x: &[Episode]| x.iter().filter(|e| e.success).count() as f64 / x.len() as f64;
    // Partially solved where the selection run saw both outcomes; scored where both runs have
    // episodes.
    let subset: Vec<usize> =
        (0..s.len()).filter(|&c| s[c].0 > 0 && s[c].0 < s[c].1 && b[c].1 > 0 && n[c].1 > 0).collect();
    let pooled = |t: &[(usize, usize)]| rate(subset.iter().fold((0, 0), |a, &c| (a.0 + t[c].0, a.1 + t[c].1)));
    BinReport {
        episodes: (base.len(), new.len()),
        overall: (overall(base), overall(new)),
        cells: s.len(),
        subset_success: (pooled(&b), pooled(&n)),
        improved: subset.iter().filter(|&&c| rate(n[c]) > rate(b[c])).count(),
        regressed: subset.iter().filter(|&&c| rate(n[c]) < rate(b[c])).count(),
        subset,
    }
}

pub fn run(args: Args) -> Result<()> {
    let spec = wgrl_envs::spec(&args.env)?;
    if args.bins < 2 {
        bail!("--bins must be at least 2");
    }
    let columns = args
        .by
        .iter()
        .map(|name| {
            spec.obs.iter().position(|o| o == name).with_context(|| {
                format!("--by {name}: {} has no such observation (it has {})", args.env, spec.obs.join(", "))
            })
        })
        .collect::<Result<Vec<usize>>>()?;
    let od = spec.obs_dim();
    let (select, base, new) = (read(&args.select, od)?, read(&args.base, od)?, read(&args.new, od)?);
    let r = report(&select, &base, &new, &columns, args.bins);
    println!(
        "| | base | new |\n|---|---|---|\n| episodes | {} | {} |\n| overall success | {:.4} | {:.4} |\n\
         | partially solved bins (0 < success < 1 in {}) | {} of {} | |\n| their success | {:.4} | {:.4} |\n\
         | bins improved / regressed / partially solved | | {} / {} / {} |",
        r.episodes.0,
        r.episodes.1,
        r.overall.0,
        r.overall.1,
        args.select.display(),
        r.subset.len(),
        r.cells,
        r.subset_success.0,
        r.subset_success.1,
        r.improved,
        r.regressed,
        r.subset.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(success: bool, x: f32) -> Episode {
        Episode { success, initial_obs: vec![x] }
    }

    /// Four bins of one feature, by hand: the selection run solves bin 0 never, bin 3 always,
    /// bins 1 and 2 sometimes; on those two the new policy improves bin 1 only.
    #[test]
    fn the_partially_solved_bins_and_their_success_by_hand() {
        let select: Vec<Episode> = [(false, 0.0), (false, 0.1), (true, 1.0), (false, 1.1), (true, 2.0), (false, 2.1)]
            .into_iter()
            .chain([(true, 3.0), (true, 3.1)])
            .map(|(s, x)| ep(s, x))
            .collect();
        // Edges at the 2nd, 4th and 6th sorted values: 1.0, 2.0, 3.0.
        assert_eq!(edges(&select, &[0], 4), vec![vec![1.0, 2.0, 3.0]]);
        let base = vec![ep(false, 0.5), ep(false, 1.5), ep(false, 1.6), ep(true, 2.5), ep(true, 2.6), ep(true, 3.5)];
        let new = vec![ep(false, 0.5), ep(true, 1.5), ep(false, 1.6), ep(true, 2.5), ep(false, 2.6), ep(true, 3.5)];
        let r = report(&select, &base, &new, &[0], 4);
        assert_eq!(r.subset, vec![1, 2]);
        assert_eq!(r.overall, (0.5, 0.5));
        // Bins 1 and 2 pooled: base 2 of 4, new 2 of 4; bin 1 rose from 0/2 to 1/2, bin 2 fell.
        assert_eq!(r.subset_success, (0.5, 0.5));
        assert_eq!((r.improved, r.regressed), (1, 1));
        assert_eq!(r.cells, 4);
    }

    #[test]
    fn a_grid_of_two_features_is_row_major() {
        let e = Episode { success: true, initial_obs: vec![0.7, 0.2] };
        let cuts = vec![vec![0.5], vec![0.5]];
        assert_eq!(cell(&e, &[0, 1], &cuts, 2), 2);
        assert_eq!(cell(&e, &[1, 0], &cuts, 2), 1);
    }
}
