//! The standard datasets of every env (`wgrl dataset make`), as [D4RL] names its own: `expert`
//! (the scripted expert at a small action noise), `medium` (the expert at the noise where it
//! succeeds about half the time), `random` (uniform actions) and `mixed` (a third of each, merged
//! as a replay buffer holds them). Sizes are fixed per env, in episodes; made on the CPU backend,
//! so that every machine makes the same bytes from the same seed.

/// A standard dataset kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Expert,
    Medium,
    Random,
    Mixed,
}

impl Kind {
    pub const ALL: [Kind; 4] = [Kind::Expert, Kind::Medium, Kind::Random, Kind::Mixed];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Expert => "expert",
            Kind::Medium => "medium",
            Kind::Random => "random",
            Kind::Mixed => "mixed",
        }
    }
}

impl std::str::FromStr for Kind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Kind::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| {
            let names: Vec<_> = Kind::ALL.iter().map(|k| k.name()).collect();
            format!("'{s}' is not a dataset kind ({})", names.join(", "))
        })
    }
}

/// How an env's standard datasets are made.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recipe {
    pub env: &'static str,
    /// Episodes in every kind (`mixed`: a third from each of the others, the remainder expert).
    pub episodes: usize,
    /// Gaussian action noise of the expert (σ in half-ranges of each action) for `expert`.
    pub expert_noise: f32,
    /// The noise at which the expert succeeds about half the time (pendulum and quadruped,
    /// which have no success: about halfway between the expert's and random return).
    pub medium_noise: f32,
    /// The reference scores of normalized scores: the `expert` and `random` datasets' success
    /// rates (seed 0), or their mean returns where the env has no success (`by_return`).
    pub expert_score: f64,
    pub random_score: f64,
    pub by_return: bool,
}

/// Every env's recipe. Medium levels come from the expert's noise-success curves
/// (docs/benchmarks.md) and were checked with `wgrl dataset make` (docs/datasets.md's table).
pub const RECIPES: [Recipe; 9] = [
    Recipe {
        env: "pendulum",
        episodes: 200,
        expert_noise: 0.1,
        medium_noise: 1.5,
        expert_score: -141.59,
        random_score: -1229.7,
        by_return: true,
    },
    Recipe {
        env: "nav",
        episodes: 500,
        expert_noise: 0.1,
        medium_noise: 6.0,
        expert_score: 0.966,
        random_score: 0.014,
        by_return: false,
    },
    Recipe {
        env: "insert-top",
        episodes: 300,
        expert_noise: 0.05,
        medium_noise: 0.115,
        expert_score: 1.0,
        random_score: 0.0,
        by_return: false,
    },
    Recipe {
        env: "insert-side",
        episodes: 300,
        expert_noise: 0.05,
        medium_noise: 0.112,
        expert_score: 1.0,
        random_score: 0.0,
        by_return: false,
    },
    Recipe {
        env: "drawer",
        episodes: 300,
        expert_noise: 0.05,
        medium_noise: 0.135,
        expert_score: 1.0,
        random_score: 0.0,
        by_return: false,
    },
    Recipe {
        env: "handover",
        episodes: 300,
        expert_noise: 0.05,
        medium_noise: 0.165,
        expert_score: 1.0,
        random_score: 0.0,
        by_return: false,
    },
    Recipe {
        env: "belt",
        episodes: 300,
        expert_noise: 0.05,
        medium_noise: 0.14,
        expert_score: 1.0,
        random_score: 0.0,
        by_return: false,
    },
    Recipe {
        env: "quadruped",
        episodes: 100,
        expert_noise: 0.05,
        medium_noise: 0.13,
        expert_score: 17.9,
        random_score: -3.32,
        by_return: true,
    },
    Recipe {
        env: "quadruped-nav",
        episodes: 300,
        expert_noise: 0.05,
        medium_noise: 0.3,
        expert_score: 0.907,
        random_score: 0.03,
        by_return: false,
    },
];

/// The recipe of `env` (of its base name: `nav:site_seed=7` is made as `nav` is, at its site),
/// or an error naming the envs that have one.
pub fn recipe(env: &str) -> Result<&'static Recipe, String> {
    let base = wgrl_envs::parse_name(env).map_or(env, |(base, _)| base);
    RECIPES.iter().find(|r| r.env == base).ok_or_else(|| {
        let names: Vec<_> = RECIPES.iter().map(|r| r.env).collect();
        format!("no standard datasets for env '{env}' (there are for {})", names.join(", "))
    })
}

/// One collection run of a standard dataset: its policy, noise, episodes, and the seed offset
/// that keeps the parts of `mixed` apart from the kinds made alone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Part {
    pub policy: &'static str,
    pub noise: f32,
    pub episodes: usize,
    pub seed_offset: u32,
}

impl Recipe {
    /// 100 · (score − random) / (expert − random) of an evaluation's success rate, or of its mean
    /// return where the env has no success.
    pub fn normalized(&self, mean_return: f64, success_rate: f64) -> f64 {
        let score = if self.by_return { mean_return } else { success_rate };
        100.0 * (score - self.random_score) / (self.expert_score - self.random_score)
    }

    /// The collection runs of `kind`, in the order they are merged.
    pub fn parts(&self, kind: Kind) -> Vec<Part> {
        let expert = Part { policy: "expert", noise: self.expert_noise, episodes: self.episodes, seed_offset: 0 };
        let medium = Part { noise: self.medium_noise, seed_offset: 1, ..expert };
        let random = Part { policy: "random", noise: 0.0, seed_offset: 2, ..expert };
        match kind {
            Kind::Expert => vec![expert],
            Kind::Medium => vec![medium],
            Kind::Random => vec![random],
            Kind::Mixed => {
                let third = self.episodes / 3;
                let first = self.episodes - 2 * third;
                vec![
                    Part { episodes: first, seed_offset: 3, ..expert },
                    Part { episodes: third, seed_offset: 4, ..medium },
                    Part { episodes: third, seed_offset: 5, ..random },
                ]
            }
        }
    }
}
