//! SAC's replay buffer (a ring of f32 transitions, saved with a JSON header) and the host-side minibatch.

use super::*;

/// A uniform replay buffer of transitions, a ring of `capacity` rows stored as `f32`.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    /// Rows filled.
    len: usize,
    /// The row the next transition goes to.
    pos: usize,
    /// Observations `s` (capacity x obs_dim).
    obs: Vec<f32>,
    /// Actions `y` in tanh space (capacity x act_dim).
    act: Vec<f32>,
    /// Rewards `r` (capacity).
    reward: Vec<f32>,
    /// Next observations `s'` (capacity x obs_dim).
    next_obs: Vec<f32>,
    /// 1 where `s'` is terminal (not merely truncated), else 0 (capacity).
    done: Vec<f32>,
}

/// The JSON header of a saved replay buffer.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ReplayHeader {
    format: String,
    version: u32,
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    len: usize,
    pos: usize,
}

/// The `format` field of a saved replay buffer.
const REPLAY_FORMAT: &str = "causil-sac-replay";

impl Replay {
    /// An empty buffer for `capacity` transitions (memory grows as it fills).
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize) -> Replay {
        Replay {
            obs_dim,
            act_dim,
            capacity,
            len: 0,
            pos: 0,
            obs: Vec::new(),
            act: Vec::new(),
            reward: Vec::new(),
            next_obs: Vec::new(),
            done: Vec::new(),
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the buffer is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds a transition (`obs`, `next_obs`: obs_dim; `act`: act_dim), overwriting the
    /// oldest once full.
    pub fn push(&mut self, obs: &[f64], act: &[f32], reward: f64, next_obs: &[f64], done: bool) {
        let (o, a, i) = (self.obs_dim, self.act_dim, self.pos);
        let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        if self.len < self.capacity && i == self.len {
            self.obs.extend(f32s(obs));
            self.act.extend_from_slice(act);
            self.reward.push(reward as f32);
            self.next_obs.extend(f32s(next_obs));
            self.done.push(f32::from(u8::from(done)));
            self.len += 1;
        } else {
            self.obs[i * o..(i + 1) * o].copy_from_slice(&f32s(obs));
            self.act[i * a..(i + 1) * a].copy_from_slice(act);
            self.reward[i] = reward as f32;
            self.next_obs[i * o..(i + 1) * o].copy_from_slice(&f32s(next_obs));
            self.done[i] = f32::from(u8::from(done));
        }
        self.pos = (self.pos + 1) % self.capacity;
    }

    /// Row `i`: `(s, y, r, s', done)`.
    pub fn transition(&self, i: usize) -> (&[f32], &[f32], f32, &[f32], bool) {
        let (o, a) = (self.obs_dim, self.act_dim);
        (
            &self.obs[i * o..(i + 1) * o],
            &self.act[i * a..(i + 1) * a],
            self.reward[i],
            &self.next_obs[i * o..(i + 1) * o],
            self.done[i] > 0.5,
        )
    }

    /// Copies the rows `idx` into `batch` (cleared first).
    pub(super) fn gather(&self, idx: &[usize], batch: &mut HostBatch) {
        let (o, a) = (self.obs_dim, self.act_dim);
        batch.clear();
        for &i in idx {
            batch.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            batch.act.extend_from_slice(&self.act[i * a..(i + 1) * a]);
            batch.reward.push(self.reward[i]);
            batch
                .next_obs
                .extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            batch.done.push(self.done[i]);
        }
    }

    /// Writes the buffer: an 8-byte little-endian header length, the JSON header, then the
    /// filled rows of obs, act, reward, next_obs and done as little-endian `f32`.
    pub fn save(&self, path: &Path) -> Result<()> {
        let header = serde_json::to_vec(&ReplayHeader {
            format: REPLAY_FORMAT.into(),
            version: 1,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            capacity: self.capacity,
            len: self.len,
            pos: self.pos,
        })
        .map_err(|e| Error::file(path, e.to_string()))?;
        let write = || -> std::io::Result<()> {
            let mut w = BufWriter::new(fs::File::create(path)?);
            w.write_all(&(header.len() as u64).to_le_bytes())?;
            w.write_all(&header)?;
            for part in [
                &self.obs,
                &self.act,
                &self.reward,
                &self.next_obs,
                &self.done,
            ] {
                for v in part.iter() {
                    w.write_all(&v.to_le_bytes())?;
                }
            }
            w.into_inner()?.sync_all()
        };
        write().map_err(|e| Error::io(path, e))
    }

    /// Reads a buffer written by [`Replay::save`], checking its header against the sizes
    /// expected.
    pub fn load(path: &Path, obs_dim: usize, act_dim: usize, capacity: usize) -> Result<Replay> {
        let bytes = fs::read(path).map_err(|e| Error::io(path, e))?;
        let bad = |p: String| Error::file(path, p);
        let head_len = bytes
            .get(..8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
            .ok_or_else(|| bad("truncated header".into()))?;
        let header: ReplayHeader = bytes
            .get(8..8 + head_len)
            .ok_or_else(|| bad("truncated header".into()))
            .and_then(|h| serde_json::from_slice(h).map_err(|e| bad(e.to_string())))?;
        if header.format != REPLAY_FORMAT || header.version != 1 {
            return Err(bad(format!(
                "not a replay buffer of this build ({} v{})",
                header.format, header.version
            )));
        }
        if (header.obs_dim, header.act_dim, header.capacity) != (obs_dim, act_dim, capacity) {
            return Err(bad(format!(
                "holds {} -> {} transitions in a buffer of {}, expected {obs_dim} -> {act_dim} in {capacity}",
                header.obs_dim, header.act_dim, header.capacity
            )));
        }
        if header.len > capacity
            || header.pos >= capacity.max(1)
            || (header.len < capacity && header.pos != header.len)
        {
            return Err(bad(format!(
                "inconsistent fill: len {} pos {} capacity {capacity}",
                header.len, header.pos
            )));
        }
        let n = header.len;
        let sizes = [n * obs_dim, n * act_dim, n, n * obs_dim, n];
        let body = &bytes[8 + head_len..];
        if body.len() != 4 * sizes.iter().sum::<usize>() {
            return Err(bad(format!(
                "{} data bytes, but {n} transitions take {}",
                body.len(),
                4 * sizes.iter().sum::<usize>()
            )));
        }
        let mut parts = Vec::with_capacity(5);
        let mut reader = body;
        for size in sizes {
            let mut buf = vec![0u8; 4 * size];
            reader
                .read_exact(&mut buf)
                .map_err(|e| Error::io(path, e))?;
            let values: Vec<f32> = buf
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect();
            if values.iter().any(|v| !v.is_finite()) {
                return Err(bad("a stored number is not finite".into()));
            }
            parts.push(values);
        }
        let mut parts = parts.into_iter();
        let mut next = || parts.next().expect("five parts");
        Ok(Replay {
            obs_dim,
            act_dim,
            capacity,
            len: n,
            pos: header.pos,
            obs: next(),
            act: next(),
            reward: next(),
            next_obs: next(),
            done: next(),
        })
    }
}

/// A minibatch on the host, reused between steps (row-major, `B` rows).
#[derive(Default)]
pub(super) struct HostBatch {
    pub(super) obs: Vec<f32>,
    pub(super) act: Vec<f32>,
    pub(super) reward: Vec<f32>,
    pub(super) next_obs: Vec<f32>,
    pub(super) done: Vec<f32>,
    /// Reparameterisation noise for `pi(s)` and `pi(s')` (2 x B x A).
    pub(super) eps: Vec<f32>,
}

impl HostBatch {
    fn clear(&mut self) {
        self.obs.clear();
        self.act.clear();
        self.reward.clear();
        self.next_obs.clear();
        self.done.clear();
        self.eps.clear();
    }
}
