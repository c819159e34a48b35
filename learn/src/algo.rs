//! The algorithm registry: names, resolved configs (defaults with a file's overrides), and
//! construction.

use burn::tensor::Device;
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use serde_json::Value;
use wgrl_engine::EnvSpec;

use crate::agent::{Agent, LearnError};
use crate::bc::{Bc, BcConfig};
use crate::cql::{Cql, CqlConfig};
use crate::iql::{Iql, IqlConfig};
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
}

impl Algo {
    pub const ALL: [Algo; 8] =
        [Algo::Sac, Algo::Rlpd, Algo::Cql, Algo::Calql, Algo::Iql, Algo::Td3bc, Algo::Bc, Algo::Fbc];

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

/// `defaults` with `overrides` applied, checked, as JSON.
fn resolve<C: AlgoConfig>(algo: Algo, defaults: C, overrides: Value) -> Result<Value, LearnError> {
    let cfg = overlay(algo.name(), defaults, overrides)?;
    cfg.validate().map_err(|e| LearnError::Config(format!("{}.{e}", algo.name())))?;
    Ok(serde_json::to_value(cfg).expect("JSON"))
}

/// The algorithm's full config: its defaults for this env with `overrides` applied, validated.
pub fn resolve_config(algo: Algo, spec: &EnvSpec, overrides: Value) -> Result<Value, LearnError> {
    match algo {
        Algo::Sac => resolve(algo, SacConfig::default(), overrides),
        Algo::Rlpd => resolve(algo, crate::rlpd::config(spec.action_dim()), overrides),
        Algo::Cql => resolve(algo, CqlConfig::default(), overrides),
        Algo::Calql => resolve(algo, CqlConfig::calql(), overrides),
        Algo::Iql => resolve(algo, IqlConfig::default(), overrides),
        Algo::Td3bc => resolve(algo, Td3BcConfig::default(), overrides),
        Algo::Bc | Algo::Fbc => resolve(algo, BcConfig::default(), overrides),
    }
}

/// Builds the learner from its resolved config on the autodiff `device`.
pub fn make(algo: Algo, cfg: &Value, spec: &EnvSpec, device: &Device) -> Result<Box<dyn Agent>, LearnError> {
    make_dims(algo, cfg, (spec.obs_dim(), spec.priv_dim(), spec.action_dim()), device)
}

/// [`make`] for observation, privileged observation and action widths (an action chunk's is
/// the chunk length times the env's).
pub fn make_dims(
    algo: Algo,
    cfg: &Value,
    (od, pd, ad): (usize, usize, usize),
    device: &Device,
) -> Result<Box<dyn Agent>, LearnError> {
    fn parse<C: DeserializeOwned>(algo: Algo, v: &Value) -> Result<C, LearnError> {
        C::deserialize(v).map_err(|e| LearnError::Config(format!("{}: {e}", algo.name())))
    }
    Ok(match algo {
        Algo::Sac | Algo::Rlpd => Box::new(Sac::new(parse(algo, cfg)?, od, pd, ad, device)),
        Algo::Cql | Algo::Calql => Box::new(Cql::new(parse(algo, cfg)?, od, pd, ad, device)),
        Algo::Iql => Box::new(Iql::new(parse(algo, cfg)?, od, ad, device)),
        Algo::Td3bc => Box::new(Td3Bc::new(parse(algo, cfg)?, od, ad, device)),
        Algo::Bc | Algo::Fbc => Box::new(Bc::new(parse(algo, cfg)?, od, ad, device)),
    })
}
