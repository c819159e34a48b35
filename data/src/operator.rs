//! A simulated teleoperator: the env's scripted expert seen through a low-degree-of-freedom
//! input device, the human of the manipulation paper's interventions and its copilot's input.
//! `expert:noise=N,axes=A,delay=D`: Gaussian noise of N × half of each action's range on the
//! expert's commands (as `--policy expert --noise N`), only A of the action's axes moved per step
//! (the rest held at 0, as a SpaceMouse user pushes one or two at a time; 0 moves every axis),
//! and a reaction delay of D steps (the command given now is what the expert meant D steps ago;
//! across an autoreset that is the previous episode's last intent). [CopRL], [HIL-SERL].

use std::collections::VecDeque;

use wgrl_engine::rng::{Draws, STREAM_OPERATOR};
use wgrl_engine::{BatchEnv, Error};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OperatorSpec {
    pub noise: f32,
    /// Axes moved per step; 0 moves every axis.
    pub axes: usize,
    /// Steps between the expert's intent and the operator's command.
    pub delay: usize,
}

impl std::str::FromStr for OperatorSpec {
    type Err = Error;
    fn from_str(text: &str) -> Result<Self, Error> {
        let bad = |reason: String| Error::Invalid { field: format!("operator '{text}'"), reason };
        let (base, params) = text.split_once(':').unwrap_or((text, ""));
        if base != "expert" {
            return Err(bad(format!("'{base}' is not a simulated operator (expert:noise=N,axes=A,delay=D)")));
        }
        let mut spec = OperatorSpec { noise: 0.0, axes: 0, delay: 0 };
        let mut seen = Vec::new();
        for kv in params.split(',').filter(|s| !s.is_empty()) {
            let (k, v) = kv.split_once('=').ok_or_else(|| bad(format!("'{kv}' is not key=value")))?;
            if seen.contains(&k) {
                return Err(bad(format!("{k} is given twice")));
            }
            seen.push(k);
            let number = |what: &str| bad(format!("{k}: '{v}' is not {what}"));
            match k {
                "noise" => {
                    spec.noise = v
                        .parse()
                        .ok()
                        .filter(|x: &f32| x.is_finite() && *x >= 0.0)
                        .ok_or_else(|| number("a non-negative number"))?
                }
                "axes" => spec.axes = v.parse().map_err(|_| number("a whole number"))?,
                "delay" => spec.delay = v.parse().map_err(|_| number("a whole number"))?,
                _ => return Err(bad(format!("unknown key {k} (noise, axes, delay)"))),
            }
        }
        Ok(spec)
    }
}

/// An [`OperatorSpec`] acting on one batch of envs: keeps each step's intents for the delay.
pub struct Operator {
    pub spec: OperatorSpec,
    step: u32,
    /// The last `delay + 1` intents, `[N, action_dim]` each, oldest first.
    intents: VecDeque<Vec<f32>>,
}

impl Operator {
    pub fn new(spec: OperatorSpec) -> Self {
        Self { spec, step: 0, intents: VecDeque::with_capacity(spec.delay + 1) }
    }

    /// The operator's commands for the batch's current states, `[N, action_dim]` in env units.
    pub fn act(&mut self, env: &mut dyn BatchEnv) -> Result<Vec<f32>, Error> {
        self.step += 1;
        let mut intent = env.expert_actions(self.spec.noise, self.step)?;
        let bounds = env.spec().actions;
        let ad = bounds.len();
        if self.spec.axes > 0 && self.spec.axes < ad {
            for (i, row) in intent.chunks_exact_mut(ad).enumerate() {
                // Past the draws the expert's noise took from this key.
                let mut draws = Draws::new(env.seed(), STREAM_OPERATOR, i as u32, self.step);
                draws.next = 1 << 16;
                let mut keep = vec![false; ad];
                let mut kept = 0;
                while kept < self.spec.axes {
                    let axis = (draws.u32() as usize) % ad;
                    kept += usize::from(!std::mem::replace(&mut keep[axis], true));
                }
                for ((x, b), keep) in row.iter_mut().zip(bounds).zip(keep) {
                    if !keep {
                        *x = 0f32.clamp(b.low, b.high);
                    }
                }
            }
        }
        if self.intents.len() > self.spec.delay {
            self.intents.pop_front();
        }
        self.intents.push_back(intent);
        Ok(self.intents.front().expect("just pushed").clone())
    }
}
