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
