//! Each lane function against libm, bit for bit, at every vector width a loop of it compiles
//! to here.

use crate::tensor::wide::{cap_width, widest, Width};

/// A pass `out[i] = f(x[i])` compiled at every width, with the libm function it stands for.
macro_rules! passes {
    ($($name:ident: $lane:path, $libm:path;)*) => {
        $(
            mod $name {
                #[inline(always)]
                fn body(x: &[f32], out: &mut [f32]) {
                    for (o, &v) in out.iter_mut().zip(x) {
                        *o = $lane(v);
                    }
                }
                super::widest! {
                    pub fn pass(x: &[f32], out: &mut [f32]) = body
                }
                pub fn libm(x: f32) -> f32 {
                    $libm(x)
                }
            }
        )*
        /// (name, the vectorised pass, libm's function).
        const PASSES: &[(&str, fn(&[f32], &mut [f32]), fn(f32) -> f32)] =
            &[$((stringify!($name), $name::pass, $name::libm)),*];
    };
}

passes! {
    expm1f: super::super::expm1f, libm::expm1f;
    tanhf: super::super::tanhf, libm::tanhf;
    expf: super::super::expf, libm::expf;
    log1pf: super::super::log1pf, libm::log1pf;
    logf: super::super::logf, libm::logf;
    softplus: super::super::softplus, crate::tensor::softplus;
    softplus_grad: super::super::softplus_grad, crate::tensor::softplus_grad;
}

/// Checks every function on the bit patterns `patterns` at every width; panics at the first
/// difference, naming the input.
fn check(patterns: impl Iterator<Item = u32> + Clone) {
    const CHUNK: usize = 1 << 14;
    let mut x = Vec::with_capacity(CHUNK);
    let (mut want, mut got) = (vec![0.0f32; CHUNK], vec![0.0f32; CHUNK]);
    let mut it = patterns.peekable();
    while it.peek().is_some() {
        x.clear();
        x.extend(it.by_ref().take(CHUNK).map(f32::from_bits));
        let (want, got) = (&mut want[..x.len()], &mut got[..x.len()]);
        for &(name, pass, libm) in PASSES {
            for (w, &v) in want.iter_mut().zip(&x) {
                *w = libm(v);
            }
            for width in [Width::Avx512, Width::Avx2, Width::Baseline] {
                cap_width(width, || pass(&x, got));
                if let Some(i) = (0..x.len()).find(|&i| got[i].to_bits() != want[i].to_bits()) {
                    panic!(
                        "{name}({:e} = {:#010x}) at {width:?}: {:e} ({:#010x}), libm {:e} ({:#010x})",
                        x[i],
                        x[i].to_bits(),
                        got[i],
                        got[i].to_bits(),
                        want[i],
                        want[i].to_bits()
                    );
                }
            }
        }
    }
}

#[test]
fn the_lane_functions_have_libm_bits_on_a_sample_of_every_range() {
    // Every 509th bit pattern (all exponents, both signs, NaNs), and each range boundary the
    // functions test with its neighbours.
    check((0..=u32::MAX / 509).map(|i| i * 509));
    let edges: [u32; 22] = [
        0x3eb1_7218,
        0x3f85_1592,
        0x4195_b844,
        0x42b1_7217,
        0x3300_0000,
        0x0080_0000,
        0x3e82_c578,
        0x3f0c_9f54,
        0x4120_0000,
        0x7f80_0000,
        0x3f80_0000,
        0x3f35_04f3,
        0x42b1_7218,
        0x42cf_f1b5,
        0x42ae_ac50,
        0x3900_0000,
        0x3ed4_13d0,
        0xbe95_f619,
        0xbf80_0000,
        0x3380_0000,
        0x41a0_0000,
        0x0000_0001,
    ];
    check(edges.iter().flat_map(|&e| {
        (0..32u32).flat_map(move |d| {
            let m = e.wrapping_add(d).wrapping_sub(16);
            [m, m | 0x8000_0000]
        })
    }));
}

#[test]
#[ignore = "every f32 for every function and width: minutes in release"]
fn the_lane_functions_have_libm_bits_on_every_f32() {
    // Two halves of the patterns, one a thread.
    std::thread::scope(|scope| {
        scope.spawn(|| check(0..=u32::MAX / 2));
        check(u32::MAX / 2 + 1..=u32::MAX);
    });
}

mod double {
    //! The f64 functions against libm at every width, on samples of every path.
    use super::super::double::{box_muller, cos_medium, log};
    use crate::rng::Stream;
    use crate::tensor::wide::{cap_width, widest, Width};

    #[inline(always)]
    fn log_body(x: &[f64], out: &mut [f64]) {
        for (o, &v) in out.iter_mut().zip(x) {
            *o = log(v);
        }
    }
    widest! {
        fn log_pass(x: &[f64], out: &mut [f64]) = log_body
    }

    #[inline(always)]
    fn cos_body(x: &[f64], out: &mut [f64]) {
        for (o, &v) in out.iter_mut().zip(x) {
            *o = cos_medium(v);
        }
    }
    widest! {
        fn cos_pass(x: &[f64], out: &mut [f64]) = cos_body
    }

    /// `pass` against `libm` on `x` at every width; panics at the first difference.
    fn check(name: &str, x: &[f64], pass: fn(&[f64], &mut [f64]), libm: fn(f64) -> f64) {
        let want: Vec<u64> = x.iter().map(|&v| libm(v).to_bits()).collect();
        let mut got = vec![0.0; x.len()];
        for width in [Width::Avx512, Width::Avx2, Width::Baseline] {
            cap_width(width, || pass(x, &mut got));
            if let Some(i) = (0..x.len()).find(|&i| got[i].to_bits() != want[i]) {
                panic!(
                    "{name}({:e} = {:#018x}) at {width:?}: {:#018x}, libm {:#018x}",
                    x[i],
                    x[i].to_bits(),
                    got[i].to_bits(),
                    want[i]
                );
            }
        }
    }

    /// `count` bit patterns each side of each of `centres`, both signs.
    fn around(centres: &[f64], count: u64) -> Vec<f64> {
        centres
            .iter()
            .flat_map(|&c| {
                (0..2 * count).flat_map(move |d| {
                    let v = f64::from_bits(c.to_bits().wrapping_add(d).wrapping_sub(count));
                    [v, -v]
                })
            })
            .collect()
    }

    /// Doubles whose high word is `hi` ± 1, with low words at the ends and spread between.
    fn high_words(his: &[u32], rng: &mut Stream) -> Vec<f64> {
        let mut out = vec![];
        for &hi in his {
            for h in [hi - 1, hi, hi + 1] {
                let lows = [0, 1, u32::MAX - 1, u32::MAX]
                    .into_iter()
                    .chain((0..256).map(|_| rng.next_u64() as u32));
                for lo in lows {
                    let v = f64::from_bits(((h as u64) << 32) | lo as u64);
                    out.extend([v, -v]);
                }
            }
        }
        out
    }

    #[test]
    fn log_and_cos_have_libm_bits_on_every_path_and_box_muller_those_of_rng() {
        let mut rng = Stream::new(4, "test-lanes-f64");
        let specials = [
            0.0,
            f64::INFINITY,
            f64::NAN,
            f64::from_bits(0x7ff0_0000_0000_0001),
            f64::MIN_POSITIVE,
            f64::from_bits(1),
            f64::from_bits(0x000f_ffff_ffff_ffff),
            f64::MAX,
            1.0,
        ];
        let mut x = around(&specials, 64);
        // Any bit pattern; Box–Muller's u1 = 1 − u; every u1 within 2²⁰ steps of 1; the
        // reduction's edges; powers of two.
        x.extend((0..1 << 20).map(|_| f64::from_bits(rng.next_u64())));
        x.extend((0..1 << 20).map(|_| 1.0 - rng.uniform()));
        x.extend((0..1u64 << 20).map(|k| 1.0 - k as f64 / (1u64 << 53) as f64));
        x.extend(high_words(
            &[0x3fe6_a09e, 0x3ff6_a09e, 0x0010_0000],
            &mut rng,
        ));
        let powers: Vec<f64> = (-1074..1024).map(|e| libm::exp2(e as f64)).collect();
        x.extend(around(&powers, 2));
        check("log", &x, log_pass, libm::log);

        // cos: Box–Muller's 2πu; any pattern of the medium range; every high-word threshold
        // of cos and rem_pio2; the doubles nearest multiples of π/2, where the first rounds
        // of the reduction cancel and the second and third are taken.
        let mut x: Vec<f64> = (0..1 << 20)
            .map(|_| 2.0 * std::f64::consts::PI * rng.uniform())
            .collect();
        x.extend((0..1 << 20).map(|_| {
            let bits = rng.next_u64();
            f64::from_bits(((bits & !(1 << 63)) % 0x4139_21fb_0000_0000) | (bits & 1 << 63))
        }));
        x.extend(around(&[0.0], 8));
        x.extend((0..8).flat_map(|d| {
            let v = f64::from_bits(0x7ff0_0000_0000_0000 + d);
            [v, -v, f64::from_bits(0x7fff_ffff_ffff_ffff - d)]
        }));
        let thresholds = [
            0x3e46_a09e,
            0x3fe9_21fb,
            0x3ff9_21fb,
            0x4002_d97c,
            0x4009_21fb,
            0x400f_6a7a,
            0x4012_d97c,
            0x4015_fdbc,
            0x4019_21fb,
            0x401c_463b,
            0x4139_21fa,
        ];
        x.extend(high_words(&thresholds, &mut rng));
        let multiples: Vec<f64> = (1..64)
            .chain([1000, 12345, 100_000, 654_321, 1_000_000])
            .map(|n| n as f64 * std::f64::consts::FRAC_PI_2)
            .collect();
        x.extend(around(&multiples, 256));
        check("cos", &x, cos_pass, libm::cos);

        for _ in 0..1 << 18 {
            let (u1, u2) = rng.box_muller_uniforms();
            let (got, want) = (box_muller(u1, u2), crate::rng::box_muller(u1, u2));
            assert_eq!(got.to_bits(), want.to_bits(), "box_muller({u1:e}, {u2:e})");
        }
    }
}
