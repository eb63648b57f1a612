//! Named random streams. Every random number in softq comes from a ChaCha20 stream derived from
//! a seed and a stream name, so that adding a consumer of one stream never shifts another.
//!
//! **Streams are keyed by stage.** A stage does not see the trial seed of its grid point: the
//! runner hands it [`stage_seed`] of its stage hash, which covers the kind, its resolved config,
//! its inputs and the trial seed (for kinds that use one). So two stages at the same trial seed
//! (MBRL and MFRL, or a pre-training and the post-training that starts from it) draw different
//! numbers, while the same stage reached from two experiments draws the same ones.
//!
//! **Derivation rule** (part of the results' identity — changing it changes every result):
//! the 32-byte ChaCha20 key of stream `name` under trial seed `seed` is
//! `SHA-256("softq-rng-v1" ‖ 0x00 ‖ seed as 8 little-endian bytes ‖ name as UTF-8)`, and the
//! generator is `ChaCha20Rng::from_seed(key)` (stream 0, word position 0). Sub-streams, e.g. one
//! per collected sequence, are named `parent/index` (`"collect/17"`).
//!
//! Conversions are fixed too: a uniform f64 in [0, 1) is `(next_u64 >> 11) · 2⁻⁵³`; a standard
//! normal is Box–Muller on two such uniforms with `libm` (the sine branch is discarded so that
//! each normal consumes exactly two words).

use rand_chacha::ChaCha20Rng;
use rand_core::{Rng, SeedableRng};
use sha2::{Digest, Sha256};

/// Well-known stream names (any string is allowed; these keep spelling consistent).
pub mod streams {
    pub const NOISE: &str = "noise";
    pub const INIT: &str = "init";
    pub const REPLAY: &str = "replay";
    pub const POLICY: &str = "policy";
    pub const COLLECT: &str = "collect";
    pub const DROPOUT: &str = "dropout";
}

/// The seed of a stage's streams: the first 8 bytes, little-endian, of
/// `SHA-256("softq-stage-seed-v1" ‖ 0x00 ‖ stage hash as hex text)`.
pub fn stage_seed(stage_hash: &str) -> u64 {
    let mut h = Sha256::new();
    h.update(b"softq-stage-seed-v1");
    h.update([0u8]);
    h.update(stage_hash.as_bytes());
    let d: [u8; 32] = h.finalize().into();
    u64::from_le_bytes(d[..8].try_into().expect("8 bytes"))
}

/// One named stream.
#[derive(Clone, Debug)]
pub struct Stream {
    rng: ChaCha20Rng,
}

/// The key of stream `name` under `seed` (see the module docs).
pub fn stream_key(seed: u64, name: &str) -> [u8; 32] {
    let mut h = Sha256::new();
    h.update(b"softq-rng-v1");
    h.update([0u8]);
    h.update(seed.to_le_bytes());
    h.update(name.as_bytes());
    h.finalize().into()
}

/// Box–Muller's cosine branch: a standard normal from u1 ∈ (0, 1] and u2 ∈ [0, 1)
/// ([`Stream::box_muller_uniforms`]).
pub fn box_muller(u1: f64, u2: f64) -> f64 {
    libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * std::f64::consts::PI * u2)
}

impl Stream {
    pub fn new(seed: u64, name: &str) -> Stream {
        Stream {
            rng: ChaCha20Rng::from_seed(stream_key(seed, name)),
        }
    }

    /// Sub-stream `name/index`, e.g. one per data-collection sequence.
    pub fn indexed(seed: u64, name: &str, index: u64) -> Stream {
        Stream::new(seed, &format!("{name}/{index}"))
    }

    /// How far the stream has run, in 32-bit words (with [`Stream::seek`]: checkpoints).
    pub fn position(&self) -> u128 {
        self.rng.get_word_pos()
    }

    /// Continues the stream from a [`Stream::position`].
    pub fn seek(&mut self, position: u128) {
        self.rng.set_word_pos(position);
    }

    pub fn next_u64(&mut self) -> u64 {
        self.rng.next_u64()
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn uniform_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box–Muller, cosine branch).
    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = self.box_muller_uniforms();
        box_muller(u1, u2)
    }

    /// The two uniforms one [`Stream::normal`] draws, in its order: u1 = 1 − uniform ∈ (0, 1]
    /// (ln is finite), then u2 = uniform.
    pub fn box_muller_uniforms(&mut self) -> (f64, f64) {
        let u1 = 1.0 - self.uniform();
        (u1, self.uniform())
    }

    /// Uniform integer in [0, n) by rejection (no modulo bias).
    pub fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "below(0)");
        let zone = u64::MAX - (u64::MAX % n);
        loop {
            let x = self.rng.next_u64();
            if x < zone {
                return x % n;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_independent() {
        let a: Vec<u64> = (0..4)
            .map({
                let mut s = Stream::new(7, "sim");
                move |_| s.next_u64()
            })
            .collect();
        let mut again = Stream::new(7, "sim");
        assert_eq!(a, (0..4).map(|_| again.next_u64()).collect::<Vec<_>>());
        assert_ne!(a[0], Stream::new(7, "noise").next_u64());
        assert_ne!(a[0], Stream::new(8, "sim").next_u64());
        assert_ne!(
            Stream::indexed(7, "collect", 1).next_u64(),
            Stream::indexed(7, "collect", 2).next_u64()
        );
    }

    /// Golden values: the derivation rule is part of every result's identity.
    #[test]
    fn stage_seed_is_frozen() {
        // Computed independently: python3 hashlib.sha256(b"softq-stage-seed-v1\x00abc").
        assert_eq!(stage_seed("abc"), 13995080083403408251);
        assert_ne!(stage_seed("abc"), stage_seed("abd"));
    }

    #[test]
    fn derivation_rule_is_frozen() {
        let mut s = Stream::new(0, "sim");
        assert_eq!(
            format!("{:016x} {:016x}", s.next_u64(), s.next_u64()),
            "d522a46fcb2b95ae 340cfbb4b2cb95ce"
        );
    }

    #[test]
    fn uniform_and_normal_ranges() {
        let mut s = Stream::new(1, "noise");
        let n = 20000;
        let (mut sum, mut sq) = (0.0, 0.0);
        for _ in 0..n {
            let u = s.uniform();
            assert!((0.0..1.0).contains(&u));
            let z = s.normal();
            sum += z;
            sq += z * z;
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "mean {mean}, var {var}"
        );
        assert!((0..100).all(|_| s.below(3) < 3));
    }
}
