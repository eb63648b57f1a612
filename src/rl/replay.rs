//! The replay buffer: fixed capacity, first in first out, uniform sampling with replacement from
//! the caller's `replay` stream (as Stable-Baselines3).

use std::path::Path;

use serde::Deserialize;

use crate::error::{InputError, Result};
use crate::nn::safetensors;
use crate::rng::Stream;
use crate::tensor::Matrix;

/// The buffer's file format, beside an agent in a checkpoint or a post-training input:
/// `replay.safetensors` (tensors `obs`, `act`, `reward`, `next_obs`, `done`, each capacity ×
/// width, F32, rows past `len` as they were) and `replay.toml` (capacity, widths, `len`,
/// `head`).
#[derive(Deserialize)]
struct ReplayToml {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    len: usize,
    head: usize,
}

/// Transitions (s, a, r, s', done), stored as f32 rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    pub capacity: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub obs: Vec<f32>,
    pub act: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1 where the episode ended by a termination rule (no bootstrapping), else 0.
    pub done: Vec<f32>,
    /// Number of transitions held (≤ capacity).
    pub len: usize,
    /// Where the next transition goes.
    pub head: usize,
}

/// A sampled minibatch.
pub struct Batch {
    pub obs: Matrix,
    pub act: Matrix,
    pub reward: Vec<f32>,
    pub next_obs: Matrix,
    pub done: Vec<f32>,
}

impl Replay {
    /// Writes `replay.safetensors` and `replay.toml` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let mut t = safetensors::Tensors::new();
        for (name, data, cols) in [
            ("obs", &self.obs, self.obs_dim),
            ("act", &self.act, self.act_dim),
            ("reward", &self.reward, 1),
            ("next_obs", &self.next_obs, self.obs_dim),
            ("done", &self.done, 1),
        ] {
            t.insert(name.to_string(), (vec![self.capacity, cols], data.clone()));
        }
        safetensors::write(&dir.join("replay.safetensors"), &t)?;
        let meta = format!(
            "capacity = {}\nobs_dim = {}\nact_dim = {}\nlen = {}\nhead = {}\n",
            self.capacity, self.obs_dim, self.act_dim, self.len, self.head
        );
        crate::artifact::write_atomic(&dir.join("replay.toml"), meta.as_bytes())
    }

    /// Reads the buffer [`Replay::save`] wrote into `dir`.
    pub fn load(dir: &Path) -> Result<Replay> {
        let m: ReplayToml =
            crate::artifact::read_toml(&dir.join("replay.toml"), "a replay description")?;
        let tpath = dir.join("replay.safetensors");
        let t = safetensors::read(&tpath)?;
        let mut r = Replay::new(m.capacity, m.obs_dim, m.act_dim);
        let take = |name: &str, dst: &mut Vec<f32>| -> Result<()> {
            match t.get(name) {
                Some((_, v)) if v.len() == dst.len() => {
                    dst.copy_from_slice(v);
                    Ok(())
                }
                _ => Err(InputError::at_path(
                    &tpath,
                    format!("tensor `{name}` missing or wrong size"),
                )
                .into()),
            }
        };
        take("obs", &mut r.obs)?;
        take("act", &mut r.act)?;
        take("reward", &mut r.reward)?;
        take("next_obs", &mut r.next_obs)?;
        take("done", &mut r.done)?;
        if m.len > m.capacity || m.head >= m.capacity {
            return Err(InputError::at_path(
                &dir.join("replay.toml"),
                format!(
                    "len = {} and head = {} do not fit capacity = {}, expected len <= capacity and head < capacity",
                    m.len, m.head, m.capacity
                ),
            )
            .into());
        }
        r.len = m.len;
        r.head = m.head;
        Ok(r)
    }

    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Replay {
        assert!(capacity > 0, "replay capacity");
        Replay {
            capacity,
            obs_dim,
            act_dim,
            obs: vec![0.0; capacity * obs_dim],
            act: vec![0.0; capacity * act_dim],
            reward: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            done: vec![0.0; capacity],
            len: 0,
            head: 0,
        }
    }

    /// Adds one transition, overwriting the oldest when full.
    pub fn push(&mut self, obs: &[f64], act: &[f64], reward: f64, next_obs: &[f64], done: bool) {
        assert_eq!(obs.len(), self.obs_dim, "observation length");
        assert_eq!(act.len(), self.act_dim, "action length");
        let i = self.head;
        let (o, a) = (self.obs_dim, self.act_dim);
        for (dst, src) in self.obs[i * o..(i + 1) * o].iter_mut().zip(obs) {
            *dst = *src as f32;
        }
        for (dst, src) in self.act[i * a..(i + 1) * a].iter_mut().zip(act) {
            *dst = *src as f32;
        }
        for (dst, src) in self.next_obs[i * o..(i + 1) * o].iter_mut().zip(next_obs) {
            *dst = *src as f32;
        }
        self.reward[i] = reward as f32;
        self.done[i] = f32::from(u8::from(done));
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// `batch` transitions drawn uniformly with replacement.
    pub fn sample(&self, batch: usize, rng: &mut Stream) -> Batch {
        assert!(self.len > 0, "sampling an empty replay buffer");
        let (o, a) = (self.obs_dim, self.act_dim);
        let mut out = Batch {
            obs: Matrix::zeros(batch, o),
            act: Matrix::zeros(batch, a),
            reward: Vec::with_capacity(batch),
            next_obs: Matrix::zeros(batch, o),
            done: Vec::with_capacity(batch),
        };
        for r in 0..batch {
            let i = rng.below(self.len as u64) as usize;
            out.obs
                .row_mut(r)
                .copy_from_slice(&self.obs[i * o..(i + 1) * o]);
            out.act
                .row_mut(r)
                .copy_from_slice(&self.act[i * a..(i + 1) * a]);
            out.next_obs
                .row_mut(r)
                .copy_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            out.reward.push(self.reward[i]);
            out.done.push(self.done[i]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifo_overwrites_the_oldest_and_samples_what_it_holds() {
        let mut r = Replay::new(3, 1, 1);
        for k in 0..5 {
            let x = k as f64;
            r.push(&[x], &[x], x, &[x + 1.0], k == 4);
        }
        assert_eq!(r.len, 3);
        // Holds transitions 2, 3, 4 (slots 2, 0, 1).
        let mut held = r.obs.clone();
        held.sort_by(f32::total_cmp);
        assert_eq!(held, vec![2.0, 3.0, 4.0]);
        let mut rng = Stream::new(1, "replay");
        let b = r.sample(50, &mut rng);
        assert!(b.obs.data.iter().all(|v| [2.0, 3.0, 4.0].contains(v)));
        for k in 0..50 {
            assert_eq!(b.next_obs.data[k], b.obs.data[k] + 1.0);
            assert_eq!(b.done[k], f32::from(u8::from(b.obs.data[k] == 4.0)));
        }
        // Every held transition is drawn.
        for v in [2.0, 3.0, 4.0] {
            assert!(b.obs.data.contains(&v));
        }
    }

    #[test]
    fn a_saved_buffer_loads_equal_and_a_bad_description_is_an_error() {
        let mut r = Replay::new(3, 2, 1);
        for k in 0..4 {
            let x = k as f64;
            r.push(&[x, -x], &[0.5], x, &[x + 1.0, x], k == 3);
        }
        let dir = std::env::temp_dir().join(format!("softq-replay-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        r.save(&dir).unwrap();
        assert_eq!(Replay::load(&dir).unwrap(), r);
        // A length past the capacity would index past the stored rows.
        std::fs::write(
            dir.join("replay.toml"),
            "capacity = 3\nobs_dim = 2\nact_dim = 1\nlen = 4\nhead = 1\n",
        )
        .unwrap();
        let err = Replay::load(&dir).unwrap_err().to_string();
        assert!(
            err.contains("replay.toml") && err.contains("len = 4"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
