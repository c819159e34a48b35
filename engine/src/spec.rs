//! What an environment declares about itself: the meaning of every observation and action entry,
//! bounds, control rate, episode limit, and the layout of its state value.

/// One action entry and the bounds it is clipped to.
#[derive(Clone, Copy, Debug)]
pub struct ActionBound {
    pub name: &'static str,
    pub low: f32,
    pub high: f32,
}

/// How the 4-byte words of a state field are read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FieldKind {
    F32,
    U32,
}

/// A named run of 4-byte words in the state value (`len` > 1 for arrays).
#[derive(Clone, Copy, Debug)]
pub struct StateField {
    pub name: &'static str,
    pub kind: FieldKind,
    pub len: usize,
}

impl StateField {
    pub const fn f32(name: &'static str) -> Self {
        Self { name, kind: FieldKind::F32, len: 1 }
    }
    pub const fn u32(name: &'static str) -> Self {
        Self { name, kind: FieldKind::U32, len: 1 }
    }
    pub const fn f32s(name: &'static str, len: usize) -> Self {
        Self { name, kind: FieldKind::F32, len }
    }
    pub const fn u32s(name: &'static str, len: usize) -> Self {
        Self { name, kind: FieldKind::U32, len }
    }
}

/// Name lists joined at compile time, for specs whose observations are built from parts (a
/// wrong total `N` fails to compile).
pub const fn join_names<const N: usize>(parts: &[&[&'static str]]) -> [&'static str; N] {
    let mut out = [""; N];
    let (mut i, mut k) = (0, 0);
    while i < parts.len() {
        let mut j = 0;
        while j < parts[i].len() {
            out[k] = parts[i][j];
            k += 1;
            j += 1;
        }
        i += 1;
    }
    assert!(k == N, "the parts do not add up to N names");
    out
}

/// The static description of an environment.
#[derive(Clone, Debug)]
pub struct EnvSpec {
    pub name: &'static str,
    /// Policy observation, one name per entry.
    pub obs: &'static [&'static str],
    /// Privileged observation for critics only.
    pub priv_obs: &'static [&'static str],
    pub actions: &'static [ActionBound],
    pub control_hz: f32,
    /// Episodes are truncated (not terminated) after this many steps.
    pub max_episode_steps: u32,
    /// The state value, in order; the words add up to `size_of::<Env::State>() / 4`.
    pub state: &'static [StateField],
}

impl EnvSpec {
    pub fn obs_dim(&self) -> usize {
        self.obs.len()
    }
    pub fn priv_dim(&self) -> usize {
        self.priv_obs.len()
    }
    pub fn action_dim(&self) -> usize {
        self.actions.len()
    }
    pub fn state_words(&self) -> usize {
        self.state.iter().map(|f| f.len).sum()
    }
}
