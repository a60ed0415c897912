//! The dense-layer kernel of [`super::network`]: `out[b][o] = act(acc)` with `acc = bias[o]`, then
//! `acc = fma(x[b][i], w[o][i], acc)` for `i = 0, 1, ...`. The weights come by blocks of [`LANES`]
//! outputs (`[block][in][lane]`), so the kernel holds tiles of `R` states by `B` blocks in vector
//! registers, loads each weight vector once per tile and broadcasts each input.
//!
//! Every output is the same sequence of correctly rounded fused multiply-adds whatever the tile, the
//! batch, the state's position in it and the instruction set: AVX-512 and AVX2 with FMA (chosen at
//! run time with `is_x86_feature_detected!`, so the binaries run on any x86-64), or portable code
//! (`f32::mul_add`, hardware FMA on aarch64, the C library's correctly rounded `fmaf` elsewhere).
//! All of them give the same bits; the tests compare them.

use super::network::fast_tanh;

/// Outputs per block: one AVX-512 register, two AVX2 registers.
pub(crate) const LANES: usize = 16;

/// A layer's weights and biases in the kernel's layout: the weights by blocks of [`LANES`]
/// outputs, `[block][input][lane]`, and the biases padded to whole blocks, zero beyond the last
/// output.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Blocked {
    blocks: Vec<f32>,
    bias: Vec<f32>,
    input: usize,
    output: usize,
}

impl Blocked {
    /// The layer `out[o] = bias[o] + sum_i w(o, i) * x[i]` of `output` outputs over `input` inputs
    /// (no bias: zero).
    pub(crate) fn new(
        output: usize,
        input: usize,
        w: impl Fn(usize, usize) -> f32,
        bias: Option<&[f32]>,
    ) -> Self {
        let padded = output.div_ceil(LANES) * LANES;
        let mut blocks = vec![0.0f32; input * padded];
        for o in 0..output {
            let (k, lane) = (o / LANES, o % LANES);
            for i in 0..input {
                blocks[(k * input + i) * LANES + lane] = w(o, i);
            }
        }
        let mut padded_bias = vec![0.0f32; padded];
        if let Some(bias) = bias {
            padded_bias[..output].copy_from_slice(bias);
        }
        Self {
            blocks,
            bias: padded_bias,
            input,
            output,
        }
    }

    /// `batch` states of `x` (row-major, `input` each) through the layer into `out` (`output`
    /// each), through tanh if asked, with the kernel `isa`.
    pub(crate) fn apply(&self, isa: Isa, x: &[f32], batch: usize, out: &mut [f32], tanh: bool) {
        assert!(x.len() >= batch * self.input && out.len() >= batch * self.output);
        assert!(isa.supported(), "{isa:?} on a CPU without it");
        match isa {
            Isa::Portable => portable(self, x, batch, out, tanh),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 and FMA (checked above); the slices' lengths were checked.
            #[allow(unsafe_code)]
            Isa::Avx2 => unsafe { x86::avx2(self, x, batch, out, tanh) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX-512F (checked above); the slices' lengths were checked.
            #[allow(unsafe_code)]
            Isa::Avx512 => unsafe { x86::avx512(self, x, batch, out, tanh) },
        }
    }
}

/// Which implementation runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Isa {
    /// Portable scalar code.
    Portable,
    /// AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX-512F.
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    /// True when this CPU runs this implementation.
    fn supported(self) -> bool {
        match self {
            Isa::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => {
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => std::is_x86_feature_detected!("avx512f"),
        }
    }

    /// Every implementation this CPU runs, the widest last.
    pub(crate) fn available() -> Vec<Isa> {
        let all = [
            Isa::Portable,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512,
        ];
        all.into_iter().filter(|isa| isa.supported()).collect()
    }

    /// The widest implementation this CPU runs (detected once).
    pub(crate) fn best() -> Isa {
        static BEST: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
        *BEST.get_or_init(|| *Self::available().last().expect("the portable kernel"))
    }
}

/// Writes one block's accumulated lanes of state `row`, through tanh if asked.
#[inline(always)]
fn store(
    mut lanes: [f32; LANES],
    layer: &Blocked,
    row: usize,
    block: usize,
    out: &mut [f32],
    tanh: bool,
) {
    if tanh {
        for v in lanes.iter_mut() {
            *v = fast_tanh(*v);
        }
    }
    let start = block * LANES;
    let n = LANES.min(layer.output - start);
    out[row * layer.output + start..][..n].copy_from_slice(&lanes[..n]);
}

/// The portable kernel: one state and one block at a time, lane by lane.
fn portable(layer: &Blocked, x: &[f32], batch: usize, out: &mut [f32], tanh: bool) {
    let input = layer.input;
    for row in 0..batch {
        let xr = &x[row * input..][..input];
        for (k, bias) in layer.bias.chunks_exact(LANES).enumerate() {
            let mut acc: [f32; LANES] = bias.try_into().expect("a block");
            let block = &layer.blocks[k * input * LANES..][..input * LANES];
            for (xi, w) in xr.iter().zip(block.chunks_exact(LANES)) {
                for (a, wl) in acc.iter_mut().zip(w) {
                    *a = xi.mul_add(*wl, *a);
                }
            }
            store(acc, layer, row, k, out, tanh);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod x86 {
    //! The AVX-512 and AVX2 kernels. Each walks the batch in tiles: 8 states by one block while 8
    //! states remain, then one state by up to 4 blocks (so a single state still keeps several
    //! accumulators busy), the same fused multiply-adds in the same order per output.

    use std::arch::x86_64::*;

    use super::{Blocked, LANES, store};

    /// A vector of [`LANES`] floats on one instruction set.
    trait V16: Copy {
        unsafe fn load(p: *const f32) -> Self;
        unsafe fn splat(x: f32) -> Self;
        unsafe fn fma(a: Self, b: Self, c: Self) -> Self;
        unsafe fn lanes(self) -> [f32; LANES];
    }

    #[derive(Clone, Copy)]
    struct Z(__m512);

    impl V16 for Z {
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            unsafe { Z(_mm512_loadu_ps(p)) }
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> Self {
            unsafe { Z(_mm512_set1_ps(x)) }
        }
        #[inline(always)]
        unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
            unsafe { Z(_mm512_fmadd_ps(a.0, b.0, c.0)) }
        }
        #[inline(always)]
        unsafe fn lanes(self) -> [f32; LANES] {
            let mut o = [0.0; LANES];
            unsafe { _mm512_storeu_ps(o.as_mut_ptr(), self.0) };
            o
        }
    }

    #[derive(Clone, Copy)]
    struct Y(__m256, __m256);

    impl V16 for Y {
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            unsafe { Y(_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))) }
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> Self {
            unsafe { Y(_mm256_set1_ps(x), _mm256_set1_ps(x)) }
        }
        #[inline(always)]
        unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
            unsafe {
                Y(
                    _mm256_fmadd_ps(a.0, b.0, c.0),
                    _mm256_fmadd_ps(a.1, b.1, c.1),
                )
            }
        }
        #[inline(always)]
        unsafe fn lanes(self) -> [f32; LANES] {
            let mut o = [0.0; LANES];
            unsafe {
                _mm256_storeu_ps(o.as_mut_ptr(), self.0);
                _mm256_storeu_ps(o.as_mut_ptr().add(8), self.1);
            }
            o
        }
    }

    /// Tile of `R` states from `row` by `B` blocks from `block`.
    #[inline(always)]
    unsafe fn tile<V: V16, const R: usize, const B: usize>(
        layer: &Blocked,
        x: &[f32],
        row: usize,
        block: usize,
        out: &mut [f32],
        tanh: bool,
    ) {
        let input = layer.input;
        let xp = x.as_ptr();
        let wp = layer.blocks.as_ptr();
        unsafe {
            let mut acc: [[V; B]; R] =
                [std::array::from_fn(|b| V::load(layer.bias.as_ptr().add((block + b) * LANES))); R];
            for i in 0..input {
                let w: [V; B] =
                    std::array::from_fn(|b| V::load(wp.add(((block + b) * input + i) * LANES)));
                for (r, accr) in acc.iter_mut().enumerate() {
                    let xi = V::splat(*xp.add((row + r) * input + i));
                    for (a, wb) in accr.iter_mut().zip(&w) {
                        *a = V::fma(xi, *wb, *a);
                    }
                }
            }
            for (r, accr) in acc.iter().enumerate() {
                for (b, a) in accr.iter().enumerate() {
                    store(a.lanes(), layer, row + r, block + b, out, tanh);
                }
            }
        }
    }

    #[inline(always)]
    unsafe fn run<V: V16>(layer: &Blocked, x: &[f32], batch: usize, out: &mut [f32], tanh: bool) {
        let blocks = layer.bias.len() / LANES;
        let mut row = 0;
        unsafe {
            while row + 8 <= batch {
                for k in 0..blocks {
                    tile::<V, 8, 1>(layer, x, row, k, out, tanh);
                }
                row += 8;
            }
            while row < batch {
                let mut k = 0;
                while k + 4 <= blocks {
                    tile::<V, 1, 4>(layer, x, row, k, out, tanh);
                    k += 4;
                }
                while k < blocks {
                    tile::<V, 1, 1>(layer, x, row, k, out, tanh);
                    k += 1;
                }
                row += 1;
            }
        }
    }

    /// # Safety
    /// The CPU must have AVX-512F; `x` holds `batch * input` values, `out` `batch * output`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn avx512(
        layer: &Blocked,
        x: &[f32],
        batch: usize,
        out: &mut [f32],
        tanh: bool,
    ) {
        unsafe { run::<Z>(layer, x, batch, out, tanh) }
    }

    /// # Safety
    /// The CPU must have AVX2 and FMA; `x` holds `batch * input` values, `out` `batch * output`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn avx2(
        layer: &Blocked,
        x: &[f32],
        batch: usize,
        out: &mut [f32],
        tanh: bool,
    ) {
        unsafe { run::<Y>(layer, x, batch, out, tanh) }
    }
}
