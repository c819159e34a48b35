//! The algorithm registry: names, resolved configs (defaults with a file's overrides), and
//! construction.

use burn::tensor::Device;
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use serde_json::Value;
use wgrl_engine::EnvSpec;

use crate::agent::{Agent, LearnError};
use crate::bc::{Bc, BcConfig};
use crate::cql::{Cql, CqlConfig};
use crate::diffusion::{Diffusion, DiffusionConfig};
use crate::iql::{Iql, IqlConfig};
use crate::qc::{Qc, QcConfig};
use crate::sac::{Sac, SacConfig};
use crate::td3bc::{Td3Bc, Td3BcConfig};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    Sac,
    Rlpd,
    Cql,
    Calql,
    Iql,
    Td3bc,
    Bc,
    Fbc,
    Diffusion,
    Qc,
}

impl Algo {
    pub const ALL: [Algo; 10] = [
        Algo::Sac,
        Algo::Rlpd,
        Algo::Cql,
        Algo::Calql,
        Algo::Iql,
        Algo::Td3bc,
        Algo::Bc,
        Algo::Fbc,
        Algo::Diffusion,
        Algo::Qc,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Algo::Sac => "sac",
            Algo::Rlpd => "rlpd",
            Algo::Cql => "cql",
            Algo::Calql => "calql",
            Algo::Iql => "iql",
            Algo::Td3bc => "td3bc",
            Algo::Bc => "bc",
            Algo::Fbc => "fbc",
            Algo::Diffusion => "diffusion",
            Algo::Qc => "qc",
        }
    }

    /// Needs a dataset (`train.dataset` or `train.dataset_policy`): the offline learners, and
    /// RLPD, whose every minibatch is half offline data.
    pub fn needs_dataset(self) -> bool {
        !matches!(self, Algo::Sac)
    }
}

impl std::str::FromStr for Algo {
    type Err = LearnError;
    fn from_str(s: &str) -> Result<Self, LearnError> {
        Algo::ALL.into_iter().find(|a| a.name() == s).ok_or_else(|| {
            let names: Vec<_> = Algo::ALL.iter().map(|a| a.name()).collect();
            LearnError::Config(format!("algo: '{s}' is not one of {}", names.join(", ")))
        })
    }
}

/// Overlays `overrides` (a JSON object from a config file's `[section]` table) on `defaults`
/// and parses the result; unknown keys and bad values are errors that name the key.
pub fn overlay<C: Serialize + DeserializeOwned>(section: &str, defaults: C, overrides: Value) -> Result<C, LearnError> {
    let base = serde_json::to_value(defaults).expect("config is JSON");
    let Value::Object(over) = overrides else {
        return Err(LearnError::Config(format!("{section}: expected a table")));
    };
    let mut merged = base.clone();
    for (k, x) in over {
        if base.get(&k).is_none() {
            return Err(LearnError::Config(format!("{section}.{k}: unknown key")));
        }
        // One key at a time, so that a bad value's error names its key.
        let mut single = base.clone();
        single[&k] = x.clone();
        serde_json::from_value::<C>(single).map_err(|e| LearnError::Config(format!("{section}.{k}: {e}")))?;
        merged[&k] = x;
    }
    serde_json::from_value(merged).map_err(|e| LearnError::Config(format!("{section}: {e}")))
}

/// An algorithm's config: serializable, with defaults, and able to say what is wrong with it.
pub trait AlgoConfig: Serialize + DeserializeOwned {
    /// `key: what is wrong` for the first bad field.
    fn validate(&self) -> Result<(), String>;
}

/// A learner's resolved config, one variant per config type. It is written as the bare config,
/// so `config.json` keeps its layout; the run's `algo` says which variant to read it as.
#[derive(Clone, Debug, Serialize)]
#[serde(untagged)]
pub enum LearnerConfig {
    /// SAC and RLPD.
    Sac(SacConfig),
    /// CQL and Cal-QL.
    Cql(CqlConfig),
    Iql(IqlConfig),
    Td3bc(Td3BcConfig),
    /// BC and filtered BC.
    Bc(BcConfig),
    Diffusion(DiffusionConfig),
    Qc(QcConfig),
}

impl LearnerConfig {
    /// Reads `value` as `algo`'s config; errors name the algorithm.
    pub fn parse(algo: Algo, value: &Value) -> Result<Self, LearnError> {
        fn parse<C: DeserializeOwned>(algo: Algo, v: &Value) -> Result<C, LearnError> {
            C::deserialize(v).map_err(|e| LearnError::Config(format!("{}: {e}", algo.name())))
        }
        Ok(match algo {
            Algo::Sac | Algo::Rlpd => Self::Sac(parse(algo, value)?),
            Algo::Cql | Algo::Calql => Self::Cql(parse(algo, value)?),
            Algo::Iql => Self::Iql(parse(algo, value)?),
            Algo::Td3bc => Self::Td3bc(parse(algo, value)?),
            Algo::Bc | Algo::Fbc => Self::Bc(parse(algo, value)?),
            Algo::Diffusion => Self::Diffusion(parse(algo, value)?),
            Algo::Qc => Self::Qc(parse(algo, value)?),
        })
    }

    /// The discount γ, for the learners that have one (not BC, not the diffusion policy).
    pub fn gamma(&self) -> Option<f64> {
        match self {
            Self::Sac(c) => Some(c.gamma),
            Self::Cql(c) => Some(c.sac.gamma),
            Self::Iql(c) => Some(c.gamma),
            Self::Td3bc(c) => Some(c.gamma),
            Self::Qc(c) => Some(c.gamma),
            Self::Bc(_) | Self::Diffusion(_) => None,
        }
    }

    /// Whether the learner reads transitions' Monte-Carlo returns (Cal-QL's bound): online
    /// training then computes them as episodes end ([`crate::train::transitions::OnlineReturns`]).
    pub fn reads_mc_returns(&self) -> bool {
        matches!(self, Self::Cql(c) if c.calql)
    }

    /// The same config with γ replaced (a learner without γ is unchanged).
    pub fn with_gamma(mut self, gamma: f64) -> Self {
        match &mut self {
            Self::Sac(c) => c.gamma = gamma,
            Self::Cql(c) => c.sac.gamma = gamma,
            Self::Iql(c) => c.gamma = gamma,
            Self::Td3bc(c) => c.gamma = gamma,
            Self::Qc(c) => c.gamma = gamma,
            Self::Bc(_) | Self::Diffusion(_) => {}
        }
        self
    }

    /// As JSON, the way `config.json` holds it.
    pub fn to_value(&self) -> Value {
        serde_json::to_value(self).expect("configs are JSON")
    }
}

/// `defaults` with `overrides` applied and checked.
fn resolve<C: AlgoConfig>(algo: Algo, defaults: C, overrides: Value) -> Result<C, LearnError> {
    let cfg = overlay(algo.name(), defaults, overrides)?;
    cfg.validate().map_err(|e| LearnError::Config(format!("{}.{e}", algo.name())))?;
    Ok(cfg)
}

/// The algorithm's full config: its defaults for this env with `overrides` applied, validated.
pub fn resolve_config(algo: Algo, spec: &EnvSpec, overrides: Value) -> Result<LearnerConfig, LearnError> {
    use LearnerConfig as L;
    Ok(match algo {
        Algo::Sac => L::Sac(resolve(algo, SacConfig::default(), overrides)?),
        Algo::Rlpd => L::Sac(resolve(algo, crate::rlpd::config(spec.action_dim()), overrides)?),
        Algo::Cql => L::Cql(resolve(algo, CqlConfig::default(), overrides)?),
        Algo::Calql => L::Cql(resolve(algo, CqlConfig::calql(), overrides)?),
        Algo::Iql => L::Iql(resolve(algo, IqlConfig::default(), overrides)?),
        Algo::Td3bc => L::Td3bc(resolve(algo, Td3BcConfig::default(), overrides)?),
        Algo::Bc | Algo::Fbc => L::Bc(resolve(algo, BcConfig::default(), overrides)?),
        Algo::Diffusion => L::Diffusion(resolve(algo, DiffusionConfig::default(), overrides)?),
        Algo::Qc => L::Qc(resolve(algo, QcConfig::default(), overrides)?),
    })
}

/// Builds the learner from its resolved config on the autodiff `device`.
pub fn make(cfg: &LearnerConfig, spec: &EnvSpec, device: &Device) -> Box<dyn Agent> {
    make_dims(cfg, (spec.obs_dim(), spec.priv_dim(), spec.action_dim()), device)
}

/// [`make`] for observation, privileged observation and action widths (an action chunk's is
/// the chunk length times the env's).
pub fn make_dims(cfg: &LearnerConfig, (od, pd, ad): (usize, usize, usize), device: &Device) -> Box<dyn Agent> {
    match cfg.clone() {
        LearnerConfig::Sac(c) => Box::new(Sac::new(c, od, pd, ad, device)),
        LearnerConfig::Cql(c) => Box::new(Cql::new(c, od, pd, ad, device)),
        LearnerConfig::Iql(c) => Box::new(Iql::new(c, od, ad, device)),
        LearnerConfig::Td3bc(c) => Box::new(Td3Bc::new(c, od, ad, device)),
        LearnerConfig::Bc(c) => Box::new(Bc::new(c, od, ad, device)),
        LearnerConfig::Diffusion(c) => Box::new(Diffusion::new(c, od, ad, device)),
        LearnerConfig::Qc(c) => Box::new(Qc::new(c, od, ad, device)),
    }
}
