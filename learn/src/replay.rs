//! Device-resident replay: a ring of transitions stored as tensors on the learner's device, and
//! the batches sampled from one buffer or, for RLPD, from two at once (half offline, half online
//! in every update slice).

use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};

/// Transitions `[B, ·]`, all on one device. `mask` = 1 − terminated: truncated transitions keep
/// mask 1 and their `next_obs` is the terminal observation (`final_obs`), not the reset one.
#[derive(Clone, Debug)]
pub struct Batch {
    pub obs: Tensor<2>,
    pub priv_obs: Tensor<2>,
    pub action: Tensor<2>,
    pub reward: Tensor<1>,
    pub mask: Tensor<1>,
    pub next_obs: Tensor<2>,
    pub next_priv_obs: Tensor<2>,
    /// Monte-Carlo return-to-go of the transition's episode from this step (Cal-QL); zeros where
    /// unknown (online transitions).
    pub mc_return: Tensor<1>,
    /// 1 for demonstration rows (an offline dataset's), 0 for the agent's own online ones: the
    /// weight of each row in the actor's behaviour-cloning term ([CopRL]'s Eq. 7 clones the
    /// demonstrations, not the agent); in the online buffer, 1 for the steps a simulated
    /// operator controlled ([`crate::train::intervention`]).
    pub demo: Tensor<1>,
}

impl Batch {
    pub fn len(&self) -> usize {
        self.reward.dims()[0]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// `n` synthetic transitions of the given (observation, privileged, action) widths:
    /// observations N(0, 1), actions U(−1, 1), rewards N(0, 1), no terminals, returns N(0, 10²).
    /// For benchmarks, whose cost does not depend on the values.
    pub fn random(n: usize, (od, pd, ad): (usize, usize, usize), device: &Device) -> Batch {
        let normal = |d: usize| Tensor::<2>::random([n, d], Distribution::Normal(0.0, 1.0), device);
        Batch {
            obs: normal(od),
            priv_obs: normal(pd),
            action: Tensor::random([n, ad], Distribution::Uniform(-1.0, 1.0), device),
            reward: Tensor::random([n], Distribution::Normal(0.0, 1.0), device),
            mask: Tensor::ones([n], device),
            next_obs: normal(od),
            next_priv_obs: normal(pd),
            mc_return: Tensor::random([n], Distribution::Normal(0.0, 10.0), device),
            demo: Tensor::ones([n], device),
        }
    }

    /// The same rows, all marked as demonstrations (`true`) or as the agent's own (`false`).
    pub fn with_demo(self, demo: bool) -> Batch {
        let n = self.len();
        let device = self.reward.device();
        Batch { demo: if demo { Tensor::ones([n], &device) } else { Tensor::zeros([n], &device) }, ..self }
    }

    /// Rows `start..start + len`.
    pub fn rows(&self, start: usize, len: usize) -> Batch {
        Batch {
            obs: self.obs.clone().narrow(0, start, len),
            priv_obs: self.priv_obs.clone().narrow(0, start, len),
            action: self.action.clone().narrow(0, start, len),
            reward: self.reward.clone().narrow(0, start, len),
            mask: self.mask.clone().narrow(0, start, len),
            next_obs: self.next_obs.clone().narrow(0, start, len),
            next_priv_obs: self.next_priv_obs.clone().narrow(0, start, len),
            mc_return: self.mc_return.clone().narrow(0, start, len),
            demo: self.demo.clone().narrow(0, start, len),
        }
    }

    /// Rows `idx`, in that order.
    pub fn select(&self, idx: Tensor<1, Int>) -> Batch {
        Batch {
            obs: self.obs.clone().select(0, idx.clone()),
            priv_obs: self.priv_obs.clone().select(0, idx.clone()),
            action: self.action.clone().select(0, idx.clone()),
            reward: self.reward.clone().select(0, idx.clone()),
            mask: self.mask.clone().select(0, idx.clone()),
            next_obs: self.next_obs.clone().select(0, idx.clone()),
            next_priv_obs: self.next_priv_obs.clone().select(0, idx.clone()),
            mc_return: self.mc_return.clone().select(0, idx.clone()),
            demo: self.demo.clone().select(0, idx),
        }
    }

    /// Host rows into tensors on `device` (`obs`, `next_obs` `[n, od]` …), taking the vectors
    /// over rather than copying them (an offline dataset's columns are gigabytes). The rows are
    /// marked as demonstrations ([`Batch::with_demo`] says otherwise).
    #[allow(clippy::too_many_arguments)]
    pub fn from_host(
        device: &Device,
        obs: Vec<f32>,
        priv_obs: Vec<f32>,
        action: Vec<f32>,
        reward: Vec<f32>,
        mask: Vec<f32>,
        next_obs: Vec<f32>,
        next_priv_obs: Vec<f32>,
        mc_return: Vec<f32>,
    ) -> Batch {
        let n = reward.len();
        let t2 = |v: Vec<f32>| {
            let width = v.len() / n.max(1);
            Tensor::<2>::from_data(TensorData::new(v, [n, width]), device)
        };
        let t1 = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [n]), device);
        Batch {
            obs: t2(obs),
            priv_obs: t2(priv_obs),
            action: t2(action),
            reward: t1(reward),
            mask: t1(mask),
            next_obs: t2(next_obs),
            next_priv_obs: t2(next_priv_obs),
            mc_return: t1(mc_return),
            demo: Tensor::ones([n], device),
        }
    }

    /// Interleaves two equal-length batches made of `slices` minibatches each, so that minibatch k
    /// of the result is minibatch k of `a` followed by minibatch k of `b` (RLPD's symmetric
    /// sampling: every update slice is exactly half `a`, half `b`).
    pub fn interleave(a: &Batch, b: &Batch, slices: usize) -> Batch {
        fn mix2(a: Tensor<2>, b: Tensor<2>, s: usize) -> Tensor<2> {
            let [n, d] = a.dims();
            let a = a.reshape([s, n / s, d]);
            let b = b.reshape([s, n / s, d]);
            Tensor::cat(vec![a, b], 1).reshape([2 * n, d])
        }
        fn mix1(a: Tensor<1>, b: Tensor<1>, s: usize) -> Tensor<1> {
            let n = a.dims()[0];
            mix2(a.reshape([n, 1]), b.reshape([n, 1]), s).reshape([2 * n])
        }
        Batch {
            obs: mix2(a.obs.clone(), b.obs.clone(), slices),
            priv_obs: mix2(a.priv_obs.clone(), b.priv_obs.clone(), slices),
            action: mix2(a.action.clone(), b.action.clone(), slices),
            reward: mix1(a.reward.clone(), b.reward.clone(), slices),
            mask: mix1(a.mask.clone(), b.mask.clone(), slices),
            next_obs: mix2(a.next_obs.clone(), b.next_obs.clone(), slices),
            next_priv_obs: mix2(a.next_priv_obs.clone(), b.next_priv_obs.clone(), slices),
            mc_return: mix1(a.mc_return.clone(), b.mc_return.clone(), slices),
            demo: mix1(a.demo.clone(), b.demo.clone(), slices),
        }
    }
}

/// A fixed-capacity ring of transitions on the device. Memory is exactly the stored fields
/// (observations, next observations, privileged ones, actions, reward, mask, MC return), all f32.
pub struct Replay {
    /// `None` only inside [`Replay::push`], which moves the tensors out so that burn can write
    /// into them in place (a second reference would make every push copy the whole buffer).
    data: Option<Batch>,
    /// Each row's episode tag ([`Replay::push_tagged`]; NaN, equal to none, where untagged),
    /// from the first tagged push on (`None`: never tagged, and nothing kept): what online
    /// relabeling reads to keep a row's future within its own episode. Kept in `replay.bin`,
    /// so a resumed run relabels its old rows with their futures too.
    tags: Option<Tensor<1>>,
    capacity: usize,
    len: usize,
    next: usize,
}

impl Replay {
    pub fn new(capacity: usize, obs_dim: usize, priv_dim: usize, action_dim: usize, device: &Device) -> Self {
        assert!(capacity > 0, "replay capacity must be at least 1");
        let z2 = |d: usize| Tensor::<2>::zeros([capacity, d], device);
        let z1 = || Tensor::<1>::zeros([capacity], device);
        let data = Batch {
            obs: z2(obs_dim),
            priv_obs: z2(priv_dim),
            action: z2(action_dim),
            reward: z1(),
            mask: z1(),
            next_obs: z2(obs_dim),
            next_priv_obs: z2(priv_dim),
            mc_return: z1(),
            demo: z1(),
        };
        Self { data: Some(data), tags: None, capacity, len: 0, next: 0 }
    }

    /// A buffer holding exactly `batch` (an offline dataset).
    pub fn from_batch(batch: Batch) -> Self {
        let n = batch.len();
        Self { data: Some(batch), tags: None, capacity: n, len: n, next: 0 }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    /// The same rows in a buffer with room for `extra` more before the oldest is overwritten
    /// (demonstrations that an online run's interventions join).
    pub fn with_room(self, extra: usize) -> Replay {
        let d = self.contents();
        let (od, pd, ad) = (d.obs.dims()[1], d.priv_obs.dims()[1], d.action.dims()[1]);
        let mut grown = Replay::new(self.len + extra, od, pd, ad, &d.reward.device());
        grown.push(&d);
        grown
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Bytes of device memory the stored fields take.
    pub fn bytes(&self) -> usize {
        let d = self.data();
        let per_row = 2 * d.obs.dims()[1] + 2 * d.priv_obs.dims()[1] + d.action.dims()[1] + 3;
        self.capacity * per_row * 4
    }

    /// Appends `batch` (oldest rows are overwritten once full); stays on the device.
    pub fn push(&mut self, batch: &Batch) {
        self.write(batch, None);
    }

    /// [`Replay::push`], with each row's episode tag `[n]` (rows of one episode share a tag
    /// that no other episode of their env has).
    pub fn push_tagged(&mut self, batch: &Batch, tags: Tensor<1>) {
        if self.tags.is_none() {
            self.tags = Some(Tensor::full([self.capacity], f32::NAN, &batch.reward.device()));
        }
        self.write(batch, Some(tags));
    }

    fn write(&mut self, batch: &Batch, tags: Option<Tensor<1>>) {
        let mut n = batch.len();
        let mut src = 0;
        if n > self.capacity {
            // Only the last `capacity` rows survive.
            src = n - self.capacity;
            n = self.capacity;
        }
        while n > 0 {
            let run = n.min(self.capacity - self.next);
            let rows = batch.rows(src, run);
            let at = self.next..self.next + run;
            let d = self.data.take().expect("replay data");
            self.data = Some(Batch {
                obs: d.obs.slice_assign([at.clone()], rows.obs),
                priv_obs: d.priv_obs.slice_assign([at.clone()], rows.priv_obs),
                action: d.action.slice_assign([at.clone()], rows.action),
                reward: d.reward.slice_assign([at.clone()], rows.reward),
                mask: d.mask.slice_assign([at.clone()], rows.mask),
                next_obs: d.next_obs.slice_assign([at.clone()], rows.next_obs),
                next_priv_obs: d.next_priv_obs.slice_assign([at.clone()], rows.next_priv_obs),
                mc_return: d.mc_return.slice_assign([at.clone()], rows.mc_return),
                demo: d.demo.slice_assign([at.clone()], rows.demo),
            });
            if let Some(t) = self.tags.take() {
                let device = t.device();
                let rows = match &tags {
                    Some(tags) => tags.clone().narrow(0, src, run),
                    None => Tensor::full([run], f32::NAN, &device),
                };
                self.tags = Some(t.slice_assign([at], rows));
            }
            self.next = (self.next + run) % self.capacity;
            self.len = (self.len + run).min(self.capacity);
            src += run;
            n -= run;
        }
    }

    /// Overwrites the Monte-Carlo returns of the most recently pushed rows, `values` in push
    /// order (the last value is the newest row's); rows that no longer exist are skipped.
    pub fn set_recent_mc_returns(&mut self, values: Tensor<1>) {
        let given = values.dims()[0];
        let n = given.min(self.len);
        let values = values.narrow(0, given - n, n);
        // The newest `n` rows end at `next`: one run, or two where they wrap round the ring.
        let start = (self.next + self.capacity - n) % self.capacity;
        let first = n.min(self.capacity - start);
        // Moved out, as in `push`, so that burn writes in place.
        let mut d = self.data.take().expect("replay data");
        let (head, tail) = (start..start + first, 0..n - first);
        d.mc_return = d.mc_return.slice_assign([head], values.clone().narrow(0, 0, first));
        if first < n {
            d.mc_return = d.mc_return.slice_assign([tail], values.narrow(0, first, n - first));
        }
        self.data = Some(d);
    }

    /// `count` transitions drawn uniformly with replacement (indices drawn on the device).
    pub fn sample(&self, count: usize) -> Batch {
        self.select(self.sample_index(count))
    }

    /// `count` row indices drawn uniformly with replacement, on the device.
    pub fn sample_index(&self, count: usize) -> Tensor<1, Int> {
        assert!(self.len > 0, "sampling from an empty replay buffer");
        let device = self.data().reward.device();
        Tensor::<1>::random([count], Distribution::Uniform(0.0, self.len as f64), &device)
            .floor()
            .int()
            .clamp(0, self.len as i64 - 1)
    }

    /// The rows `idx`.
    pub fn select(&self, idx: Tensor<1, Int>) -> Batch {
        self.data().select(idx)
    }

    /// For rows `idx` pushed `stride` at a time (one per env each step, the capacity a multiple
    /// of `stride`), the row `steps` steps later of the same env and episode, where it has been
    /// pushed: else the latest of `steps / 2`, `steps / 4`, `steps / 8` steps later that is, else
    /// the row itself (whose next state is always of its episode).
    pub fn future(&self, idx: Tensor<1, Int>, steps: Tensor<1, Int>, stride: usize) -> Tensor<1, Int> {
        assert!(self.capacity.is_multiple_of(stride), "replay capacity not a multiple of the rows per step");
        let cap = self.capacity as i64;
        let Some(tags) = self.tags.as_ref() else { return idx };
        let own = tags.clone().select(0, idx.clone());
        // Rows pushed after row i: (next − 1 − i) mod capacity.
        let ahead = idx.clone().neg().add_scalar(self.next as i64 - 1 + cap).remainder_scalar(cap);
        let mut out = idx.clone();
        for shift in [3, 2, 1, 0] {
            let offset = steps.clone().div_scalar(1i64 << shift).mul_scalar(stride as i64);
            let row = (idx.clone() + offset.clone()).remainder_scalar(cap);
            let same = tags.clone().select(0, row.clone()).equal(own.clone());
            let ok = offset.lower_equal(ahead.clone()).bool_and(same);
            out = out.mask_where(ok, row);
        }
        out
    }

    /// For `agents` trained together whose transitions were pushed `env_rows` per agent at a
    /// time, agent-major (every push `agents · env_rows` rows; the capacity a multiple of that):
    /// `slices` minibatches of `rows` transitions per agent, each agent's drawn uniformly from
    /// its own, laid out slice-major, then agent-major (what [`crate::sac::Sac`] reads).
    pub fn sample_agents(&self, agents: usize, env_rows: usize, rows: usize, slices: usize) -> Batch {
        assert!(self.len >= agents && self.len.is_multiple_of(agents * env_rows), "replay rows not agent-striped");
        let (device, count, own) = (self.data().reward.device(), agents * rows * slices, self.len / agents);
        let local = Tensor::<1>::random([count], Distribution::Uniform(0.0, own as f64), &device)
            .floor()
            .int()
            .clamp(0, own as i64 - 1);
        let agent =
            Tensor::<1, Int>::arange(0..count as i64, &device).div_scalar(rows as i64).remainder_scalar(agents as i64);
        let push = local.clone().div_scalar(env_rows as i64).mul_scalar((agents * env_rows) as i64);
        let idx = push + agent.mul_scalar(env_rows as i64) + local.remainder_scalar(env_rows as i64);
        self.data().select(idx)
    }

    fn data(&self) -> &Batch {
        self.data.as_ref().expect("replay data")
    }

    /// Everything stored, in storage order (tests; small buffers).
    pub fn contents(&self) -> Batch {
        self.data().rows(0, self.len)
    }

    /// The stored rows' episode tags, in storage order (`None`: never tagged).
    pub fn tags(&self) -> Option<Tensor<1>> {
        self.tags.as_ref().map(|t| t.clone().narrow(0, 0, self.len))
    }

    /// One more than the largest episode tag stored (0 where none is): where a resumed run's
    /// tags start, so that its episodes never share a tag with the stored ones. Reads one number.
    pub fn next_tag(&self) -> f32 {
        match self.tags() {
            // Untagged rows are NaN, which max_pair (NaN-ignoring max) passes over.
            Some(t) if self.len > 0 => {
                let known = t.clone().equal(t.clone());
                let m = t.mask_fill(known.bool_not(), -1.0).max().into_scalar::<f32>();
                m + 1.0
            }
            _ => 0.0,
        }
    }

    /// The buffer as bytes for a checkpoint: a JSON header line (capacity, length, write
    /// position, dimensions), then each field's stored rows as little-endian f32, in storage
    /// order. Reads the stored rows back to the host once.
    pub fn to_bytes(&self) -> Vec<u8> {
        let d = self.data();
        let header = serde_json::json!({
            "format": REPLAY_FORMAT,
            "capacity": self.capacity,
            "len": self.len,
            "next": self.next,
            "obs_dim": d.obs.dims()[1],
            "priv_dim": d.priv_obs.dims()[1],
            "action_dim": d.action.dims()[1],
            "tagged": self.tags.is_some(),
        });
        let mut out = header.to_string().into_bytes();
        out.push(b'\n');
        let stored = self.contents();
        let fields = [
            stored.obs.into_data(),
            stored.priv_obs.into_data(),
            stored.action.into_data(),
            stored.reward.into_data(),
            stored.mask.into_data(),
            stored.next_obs.into_data(),
            stored.next_priv_obs.into_data(),
            stored.mc_return.into_data(),
            stored.demo.into_data(),
        ];
        let tags = self.tags().map(|t| t.into_data());
        for f in fields.into_iter().chain(tags) {
            for x in f.iter::<f32>() {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        out
    }

    /// A buffer from [`Replay::to_bytes`], on `device`; `capacity` and the dimensions must be
    /// the ones the run expects. Errors say what does not match.
    pub fn from_bytes(
        bytes: &[u8],
        capacity: usize,
        dims: (usize, usize, usize),
        device: &Device,
    ) -> Result<Self, String> {
        let nl = bytes.iter().position(|&b| b == b'\n').ok_or("no header line")?;
        let h: serde_json::Value = serde_json::from_slice(&bytes[..nl]).map_err(|e| format!("header: {e}"))?;
        let num = |k: &str| h[k].as_u64().map(|v| v as usize).ok_or(format!("header lacks '{k}'"));
        // v1 files predate the demonstration flag (their rows are all the agent's own), v1 and
        // v2 the episode tags (their rows have none).
        let (with_demo, tagged) = match h["format"].as_str() {
            Some(REPLAY_FORMAT) => (true, h["tagged"].as_bool().ok_or("header lacks 'tagged'")?),
            Some("wgrl.replay.v2") => (true, false),
            Some("wgrl.replay.v1") => (false, false),
            _ => return Err(format!("not a {REPLAY_FORMAT} file")),
        };
        let (od, pd, ad) = dims;
        let got = (num("obs_dim")?, num("priv_dim")?, num("action_dim")?);
        if got != dims {
            return Err(format!("holds obs/priv/action dims {got:?}, the env has {dims:?}"));
        }
        if num("capacity")? != capacity {
            return Err(format!("capacity {} differs from train.buffer_size {capacity}", num("capacity")?));
        }
        let (len, next) = (num("len")?, num("next")?);
        if len > capacity || next >= capacity.max(1) {
            return Err(format!("length {len} / position {next} outside capacity {capacity}"));
        }
        let widths = [od, pd, ad, 1, 1, od, pd, 1, usize::from(with_demo), usize::from(tagged)];
        let want = widths.iter().sum::<usize>() * len * 4;
        let body = &bytes[nl + 1..];
        if body.len() != want {
            return Err(format!("{} bytes of rows, {want} expected for {len} transitions", body.len()));
        }
        // Each field decoded straight from the bytes (no intermediate copy of the whole buffer).
        let mut at = 0;
        let mut field = |w: usize| {
            let bytes = &body[at..at + 4 * w * len];
            at += bytes.len();
            bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect::<Vec<f32>>()
        };
        let (o, p, a, r, m, no, np, mc) =
            (field(od), field(pd), field(ad), field(1), field(1), field(od), field(pd), field(1));
        let stored = Batch::from_host(device, o, p, a, r, m, no, np, mc).with_demo(false);
        let stored = match with_demo {
            true => Batch { demo: Tensor::from_data(TensorData::new(field(1), [len]), device), ..stored },
            false => stored,
        };
        let tags = tagged.then(|| Tensor::<1>::from_data(TensorData::new(field(1), [len]), device));
        let mut replay = Replay::new(capacity, od, pd, ad, device);
        if tagged {
            replay.tags = Some(Tensor::full([capacity], f32::NAN, device));
        }
        if len > 0 {
            replay.write(&stored, tags);
        }
        replay.next = next;
        Ok(replay)
    }
}

/// Tag of the checkpoint format of [`Replay::to_bytes`].
const REPLAY_FORMAT: &str = "wgrl.replay.v3";
