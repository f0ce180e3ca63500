//! Weight matrices times activations, for every GGUF weight format the engine runs, on our
//! own kernels.
//!
//! **Layout.** At load time each matrix is re-laid ("repacked") into groups of 16 output rows.
//! Within a group, for each block of the format (32 values, or 256 for the K-quants), the
//! sixteen rows' quantized values are interleaved four bytes at a time: one 64-byte vector
//! holds the same four weights of all sixteen rows, and the block's scales are stored as
//! vectors of sixteen. A kernel multiplies such a vector with four activation bytes broadcast
//! to all lanes (`vpdpbusd` with AVX-512 VNNI; `vpmaddubsw` + `vpmaddwd` without), so each
//! 32-bit lane accumulates one output row: no horizontal sums, no per-row scalar work, and the
//! weights stream through memory in order. The idea is ggml's "repack" (`block_q4_0x8`),
//! applied to every format. See [`layout`] for each format's tile.
//!
//! **Activations** are quantized once per matrix input (see [`Activations`]), exactly as ggml
//! does, so the integer sums are the ones llama.cpp computes: int8 blocks of 32 with an f16
//! scale (`Q8_0`/`Q8_1`) for the 32-value formats, int8 blocks of 256 with an f32 scale and
//! sums per 16 (`Q8_K`) for the K-quants. Float weights (F32, F16) multiply f32 activations.
//!
//! **Kernels** are chosen at run time ([`Isa::detect`]): AVX-512 with VNNI, AVX-512 (F, BW,
//! VL) without it, AVX2 + FMA + F16C, or portable scalar code (also the reference the SIMD
//! kernels are tested against). AMX is never used.
//!
//! Formats without a kernel here (Q2_K, Q3_K, the IQ formats, BF16, ...) are dequantized to
//! f32 at load: correct, four to sixteen times the memory, slow.

pub mod layout;
mod scalar;
#[cfg(target_arch = "x86_64")]
mod x86;

use crate::engine::threads::Buf;
use candle_core::quantized::GgmlDType;
use half::f16;
use std::ops::Range;

/// Output rows per group: one 32-bit lane of a 512-bit vector each.
pub const GROUP: usize = 16;

/// Activation rows [`Matrix::matmul_groups`] takes through all its groups before the next
/// rows: 64 rows of a 576- or 1,536-wide input (37–98 KiB of 8-bit values) stay in a Zen 2's
/// 512 KiB L2 together with a thread's share of the weights. Measured on the AMD EPYC, one
/// thread, a 1536 × 576 Q4_1 matrix times 4,096 rows: 46–74 GOPS unblocked, 88–102 at 64
/// rows (16–256 all did about as well); 576 × 1536: 52–54 → 74–84.
pub const ROW_BLOCK: usize = 64;

/// Weight formats with kernels here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    F32,
    F16,
    Q4_0,
    Q4_1,
    Q5_0,
    Q5_1,
    Q8_0,
    Q4K,
    Q5K,
    Q6K,
}

/// Which quantized form of the activations a format multiplies with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActKind {
    F32,
    /// Blocks of 32 (ggml's Q8_0/Q8_1).
    Q8,
    /// Blocks of 256 (ggml's Q8_K).
    Q8K,
}

impl Format {
    pub fn from_ggml(dtype: GgmlDType) -> Option<Format> {
        Some(match dtype {
            GgmlDType::F32 => Format::F32,
            GgmlDType::F16 => Format::F16,
            GgmlDType::Q4_0 => Format::Q4_0,
            GgmlDType::Q4_1 => Format::Q4_1,
            GgmlDType::Q5_0 => Format::Q5_0,
            GgmlDType::Q5_1 => Format::Q5_1,
            GgmlDType::Q8_0 => Format::Q8_0,
            GgmlDType::Q4K => Format::Q4K,
            GgmlDType::Q5K => Format::Q5K,
            GgmlDType::Q6K => Format::Q6K,
            _ => return None,
        })
    }

    /// Values per block (1 for floats).
    pub fn block_len(self) -> usize {
        match self {
            Format::F32 | Format::F16 => 1,
            Format::Q4_0 | Format::Q4_1 | Format::Q5_0 | Format::Q5_1 | Format::Q8_0 => 32,
            Format::Q4K | Format::Q5K | Format::Q6K => 256,
        }
    }

    /// Bytes of one block in GGUF.
    pub fn gguf_block_bytes(self) -> usize {
        match self {
            Format::F32 => 4,
            Format::F16 => 2,
            Format::Q4_0 => 18,
            Format::Q4_1 => 20,
            Format::Q5_0 => 22,
            Format::Q5_1 => 24,
            Format::Q8_0 => 34,
            Format::Q4K => 144,
            Format::Q5K => 176,
            Format::Q6K => 210,
        }
    }

    pub fn act_kind(self) -> ActKind {
        match self {
            Format::F32 | Format::F16 => ActKind::F32,
            Format::Q4K | Format::Q5K | Format::Q6K => ActKind::Q8K,
            _ => ActKind::Q8,
        }
    }
}

/// The instruction sets kernels can be built for, best first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    Scalar,
    Avx2,
    Avx512,
    Avx512Vnni,
}

impl Isa {
    /// The best instruction set this CPU has (checked once).
    pub fn detect() -> Isa {
        static BEST: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
        *BEST.get_or_init(|| {
            let all = Isa::available();
            let best = *all.last().expect("scalar is always available");
            match std::env::var("RETASK_ISA").ok().as_deref() {
                // For benchmarks and tests of the fallbacks: never above what the CPU has.
                Some("scalar") => Isa::Scalar,
                Some("avx2") if all.contains(&Isa::Avx2) => Isa::Avx2,
                Some("avx512") if all.contains(&Isa::Avx512) => Isa::Avx512,
                _ => best,
            }
        })
    }

    /// Every instruction set this CPU can run, in order.
    pub fn available() -> Vec<Isa> {
        let mut out = vec![Isa::Scalar];
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx2") && has!("fma") && has!("f16c") {
                out.push(Isa::Avx2);
                if has!("avx512f") && has!("avx512bw") && has!("avx512vl") {
                    out.push(Isa::Avx512);
                    if has!("avx512vnni") {
                        out.push(Isa::Avx512Vnni);
                    }
                }
            }
        }
        out
    }

    pub fn name(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
            Isa::Avx512Vnni => "avx512-vnni",
        }
    }
}

/// 64 bytes, aligned to 64.
#[repr(C, align(64))]
#[derive(Clone, Copy)]
struct Line([u8; 64]);

/// A 64-byte aligned byte buffer (so the repacked weight vectors are aligned).
struct AlignedBytes {
    lines: Vec<Line>,
    len: usize,
}

impl AlignedBytes {
    fn zeroed(len: usize) -> AlignedBytes {
        AlignedBytes {
            lines: vec![Line([0; 64]); len.div_ceil(64)],
            len,
        }
    }

    fn as_slice(&self) -> &[u8] {
        // SAFETY: the lines are `len.div_ceil(64) * 64 >= len` contiguous bytes.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr() as *const u8, self.len) }
    }

    fn as_mut_slice(&mut self) -> &mut [u8] {
        // SAFETY: as above, exclusively borrowed.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr() as *mut u8, self.len) }
    }
}

/// A weight matrix (`rows` outputs × `cols` inputs) in the repacked layout, with its kernel.
pub struct Matrix {
    format: Format,
    rows: usize,
    cols: usize,
    groups: usize,
    /// Bytes of one group (all its blocks), a multiple of 64.
    group_bytes: usize,
    /// Bytes of a group's scale section (the quantized values follow), a multiple of 64.
    meta_bytes: usize,
    data: AlignedBytes,
    bias: Option<Vec<f32>>,
    kernel: GroupKernel,
}

/// `(group data, meta bytes, activations, first activation row) -> [row][lane]` for one
/// 16-row group and 1 or 4 activation rows.
pub(crate) type Kernel1 = unsafe fn(&[u8], usize, &Activations, usize) -> [[f32; GROUP]; 1];
pub(crate) type Kernel4 = unsafe fn(&[u8], usize, &Activations, usize) -> [[f32; GROUP]; 4];

#[derive(Clone, Copy)]
pub(crate) struct GroupKernel {
    pub one: Kernel1,
    pub four: Kernel4,
}

/// Why a tensor cannot become a [`Matrix`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MatrixError {
    #[error("has {cols} columns, not a multiple of the {format:?} block size {block}")]
    Width {
        format: Format,
        cols: usize,
        block: usize,
    },
    #[error("holds {got} bytes, but {rows} x {cols} {format:?} needs {want}")]
    Size {
        format: Format,
        rows: usize,
        cols: usize,
        got: usize,
        want: usize,
    },
    #[error("has a bias of {got} values for {rows} rows")]
    Bias { rows: usize, got: usize },
    #[error("was given activations of {got} columns for its {cols} columns")]
    InputWidth { cols: usize, got: usize },
    #[error("was given activations without the {kind:?} form its format multiplies")]
    InputKind { kind: ActKind },
    #[error("was given an output of {got} values for {want}")]
    OutputSize { want: usize, got: usize },
    #[error("has no row {row} (it has {rows}), or the output is not {cols} values long")]
    Row {
        row: usize,
        rows: usize,
        cols: usize,
    },
    #[error("was given {got} values for {rows} x {cols} activations")]
    Values {
        rows: usize,
        cols: usize,
        got: usize,
    },
}

impl Matrix {
    /// Repacks GGUF data of `format` (`rows` × `cols`, row-major blocks) for `isa`.
    pub fn new(
        format: Format,
        rows: usize,
        cols: usize,
        gguf: &[u8],
        isa: Isa,
    ) -> Result<Matrix, MatrixError> {
        let block = format.block_len();
        if cols == 0 || !cols.is_multiple_of(block) {
            return Err(MatrixError::Width {
                format,
                cols,
                block,
            });
        }
        let want = rows
            .checked_mul(cols / block)
            .and_then(|n| n.checked_mul(format.gguf_block_bytes()))
            .unwrap_or(usize::MAX);
        if gguf.len() != want {
            return Err(MatrixError::Size {
                format,
                rows,
                cols,
                got: gguf.len(),
                want,
            });
        }
        let (meta_bytes, group_bytes) = layout::group_bytes(format, cols);
        let groups = rows.div_ceil(GROUP);
        let mut data = AlignedBytes::zeroed(groups * group_bytes);
        layout::repack(
            format,
            rows,
            cols,
            gguf,
            data.as_mut_slice(),
            meta_bytes,
            group_bytes,
        );
        Ok(Matrix {
            format,
            rows,
            cols,
            groups,
            group_bytes,
            meta_bytes,
            data,
            bias: None,
            kernel: kernel_for(format, isa),
        })
    }

    /// An f32 matrix from row-major values.
    pub fn from_f32(
        rows: usize,
        cols: usize,
        values: &[f32],
        isa: Isa,
    ) -> Result<Matrix, MatrixError> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        Matrix::new(Format::F32, rows, cols, &bytes, isa)
    }

    /// Adds `bias` to every output row.
    pub fn with_bias(mut self, bias: Vec<f32>) -> Result<Matrix, MatrixError> {
        if bias.len() != self.rows {
            return Err(MatrixError::Bias {
                rows: self.rows,
                got: bias.len(),
            });
        }
        self.bias = Some(bias);
        Ok(self)
    }

    pub fn format(&self) -> Format {
        self.format
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Number of 16-row groups (the unit of work for [`Self::matmul_groups`]).
    pub fn groups(&self) -> usize {
        self.groups
    }

    pub fn act_kind(&self) -> ActKind {
        self.format.act_kind()
    }

    /// Bytes a full product streams from memory.
    pub fn bytes(&self) -> usize {
        self.data.len
    }

    fn group(&self, g: usize) -> &[u8] {
        &self.data.as_slice()[g * self.group_bytes..(g + 1) * self.group_bytes]
    }

    /// Row `j` as f32 values (the embedding lookup of a tied output head, tests).
    pub fn dequantize_row(&self, j: usize, out: &mut [f32]) -> Result<(), MatrixError> {
        if j >= self.rows || out.len() != self.cols {
            return Err(MatrixError::Row {
                row: j,
                rows: self.rows,
                cols: self.cols,
            });
        }
        layout::dequantize_row(
            self.format,
            self.group(j / GROUP),
            self.meta_bytes,
            j % GROUP,
            self.cols,
            out,
        );
        Ok(())
    }

    /// For the groups in `groups` and every activation row `r`, writes (or, with
    /// `accumulate`, adds) `Σ_k x[r][k] · W[j][k]` (+ bias) to `out[r * stride + j - first]`
    /// (`first`: the matrix row written to column 0, for a matrix that holds two outputs).
    ///
    /// # Safety
    /// `out` must be valid for writes at every `r * stride + j - first` with `r < x.rows()`
    /// and `j` a row of these groups (`first <= j < self.rows()`), and no other thread may
    /// access those elements during the call. `x` must hold this matrix's activation kind for
    /// `cols` columns.
    pub unsafe fn matmul_groups(
        &self,
        x: &Activations,
        groups: Range<usize>,
        out: *mut f32,
        stride: usize,
        first: usize,
        accumulate: bool,
    ) {
        assert!(
            x.cols == self.cols,
            "activation width {} for a matrix of {} columns",
            x.cols,
            self.cols
        );
        assert!(
            x.has(self.act_kind()),
            "activations lack {:?}",
            self.act_kind()
        );
        assert!(groups.end <= self.groups);
        assert!(
            groups.start * GROUP >= first,
            "group {} lies before the first output row {first}",
            groups.start
        );
        let m = x.rows;
        // Rows in blocks, every group per block: a long prompt's activations (thousands of
        // rows) would otherwise be streamed from L3 or memory once per group, while a block
        // of them stays in L2 across the groups, whose weights stay there too.
        let mut block = 0;
        while block < m {
            let end = (block + ROW_BLOCK).min(m);
            for g in groups.clone() {
                self.matmul_group_rows(x, g, block..end, out, stride, first, accumulate);
            }
            block = end;
        }
    }

    /// As [`Self::matmul_groups`], for the activation rows in `runs` only: the output head
    /// computes full logits for some sequences of a pass and a few groups for the others.
    /// Meant for few rows (a decode step's), so the rows are not taken in blocks; each row's
    /// result is bit-identical to what [`Self::matmul_groups`] writes for it.
    ///
    /// # Safety
    /// As for [`Self::matmul_groups`], for the rows in `runs`.
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn matmul_groups_of_rows(
        &self,
        x: &Activations,
        groups: Range<usize>,
        runs: &[Range<usize>],
        out: *mut f32,
        stride: usize,
        first: usize,
        accumulate: bool,
    ) {
        assert!(
            x.cols == self.cols && x.has(self.act_kind()),
            "activations of {} columns ({:?} wanted) for a matrix of {} columns",
            x.cols,
            self.act_kind(),
            self.cols
        );
        assert!(groups.end <= self.groups && groups.start * GROUP >= first);
        assert!(runs.iter().all(|r| r.end <= x.rows));
        for g in groups {
            for rows in runs {
                self.matmul_group_rows(x, g, rows.clone(), out, stride, first, accumulate);
            }
        }
    }

    /// One group of output rows for activation rows `rows`, four at a time.
    ///
    /// # Safety
    /// As for [`Self::matmul_groups`].
    #[allow(clippy::too_many_arguments)]
    #[inline]
    unsafe fn matmul_group_rows(
        &self,
        x: &Activations,
        g: usize,
        rows: Range<usize>,
        out: *mut f32,
        stride: usize,
        first: usize,
        accumulate: bool,
    ) {
        let data = self.group(g);
        let base = g * GROUP;
        let lanes = GROUP.min(self.rows - base);
        let store = |r: usize, vals: &[f32; GROUP]| {
            let row = out.add(r * stride + base - first);
            for (i, &v) in vals.iter().enumerate().take(lanes) {
                let v = match &self.bias {
                    Some(b) => v + b[base + i],
                    None => v,
                };
                let p = row.add(i);
                if accumulate {
                    *p += v;
                } else {
                    *p = v;
                }
            }
        };
        let mut r = rows.start;
        while r + 4 <= rows.end {
            let v = (self.kernel.four)(data, self.meta_bytes, x, r);
            for (i, v) in v.iter().enumerate() {
                store(r + i, v);
            }
            r += 4;
        }
        while r < rows.end {
            let v = (self.kernel.one)(data, self.meta_bytes, x, r);
            store(r, &v[0]);
            r += 1;
        }
    }

    /// `out = x · Wᵀ` (`x.rows()` × `self.rows()`, row-major) on the calling thread.
    pub fn matmul(&self, x: &Activations, out: &mut [f32]) -> Result<(), MatrixError> {
        if x.cols != self.cols {
            return Err(MatrixError::InputWidth {
                cols: self.cols,
                got: x.cols,
            });
        }
        if !x.has(self.act_kind()) {
            return Err(MatrixError::InputKind {
                kind: self.act_kind(),
            });
        }
        let want = x.rows * self.rows;
        if out.len() != want {
            return Err(MatrixError::OutputSize {
                want,
                got: out.len(),
            });
        }
        // SAFETY: `out` covers every element written and is exclusively borrowed; the
        // activations were checked above.
        unsafe { self.matmul_groups(x, 0..self.groups, out.as_mut_ptr(), self.rows, 0, false) };
        Ok(())
    }
}

fn kernel_for(format: Format, isa: Isa) -> GroupKernel {
    #[cfg(target_arch = "x86_64")]
    if let Some(k) = x86::kernel(format, isa) {
        return k;
    }
    let _ = isa;
    scalar::kernel(format)
}

/// One matrix input in the forms the kernels need: f32 values, and/or int8 blocks of 32
/// (ggml's `Q8_0` scale, plus `Σq` and the `Q8_1` sum term), and/or int8 blocks of 256
/// (ggml's `Q8_K`: f32 scale, sums per 16).
///
/// Rows are written by [`Self::set_row`] through a shared reference, so the members of a
/// thread team can quantize different rows of one input at once (each row by one member).
#[derive(Default)]
pub struct Activations {
    rows: usize,
    cols: usize,
    want_f32: bool,
    want_q8: bool,
    want_q8k: bool,
    pub(crate) f32s: Buf<f32>,
    pub(crate) q8: Buf<i8>,
    pub(crate) q8_d: Buf<f32>,
    /// `f16(d · Σq)` as llama.cpp's block_q8_1 stores it.
    pub(crate) q8_s: Buf<f32>,
    /// `Σq`, exact.
    pub(crate) q8_sum: Buf<i32>,
    pub(crate) k8: Buf<i8>,
    pub(crate) k8_d: Buf<f32>,
    /// Sums of 16 values.
    pub(crate) k8_sum16: Buf<i32>,
    /// Sums of 32 values.
    pub(crate) k8_sum32: Buf<i32>,
}

impl Activations {
    /// Makes room for `rows` × `cols` in the given forms (contents undefined until set).
    pub fn resize(&mut self, rows: usize, cols: usize, kinds: &[ActKind]) {
        self.rows = rows;
        self.cols = cols;
        self.want_f32 = kinds.contains(&ActKind::F32);
        self.want_q8 = kinds.contains(&ActKind::Q8) && cols.is_multiple_of(32);
        self.want_q8k = kinds.contains(&ActKind::Q8K) && cols.is_multiple_of(256);
        let n = rows * cols;
        if self.want_f32 {
            self.f32s.resize(n);
        }
        if self.want_q8 {
            self.q8.resize(n);
            self.q8_d.resize(n / 32);
            self.q8_s.resize(n / 32);
            self.q8_sum.resize(n / 32);
        }
        if self.want_q8k {
            self.k8.resize(n);
            self.k8_d.resize(n / 256);
            self.k8_sum16.resize(n / 16);
            self.k8_sum32.resize(n / 32);
        }
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    pub fn has(&self, kind: ActKind) -> bool {
        match kind {
            ActKind::F32 => self.want_f32,
            ActKind::Q8 => self.want_q8,
            ActKind::Q8K => self.want_q8k,
        }
    }

    /// Resizes for `rows` × `cols` and fills every row (single-threaded convenience). A form
    /// in `kinds` whose blocks do not divide `cols` is left out (see [`Self::has`]).
    pub fn set(
        &mut self,
        x: &[f32],
        rows: usize,
        cols: usize,
        kinds: &[ActKind],
    ) -> Result<(), MatrixError> {
        if rows.checked_mul(cols) != Some(x.len()) {
            return Err(MatrixError::Values {
                rows,
                cols,
                got: x.len(),
            });
        }
        self.resize(rows, cols, kinds);
        for r in 0..rows {
            // SAFETY: exclusive borrow; each row once.
            unsafe { self.set_row(r, &x[r * cols..(r + 1) * cols]) };
        }
        Ok(())
    }

    /// Quantizes row `r` from `x` (`cols` values).
    ///
    /// # Safety
    /// No other thread may write or read row `r` of these activations during the call.
    pub unsafe fn set_row(&self, r: usize, x: &[f32]) {
        self.set_cols(r, 0..self.cols, x);
    }

    /// Quantizes columns `cols` of row `r` from `x` (`cols.len()` values). The range must
    /// consist of whole blocks of every form held (32 values for Q8, 256 for Q8K), so that
    /// team members can fill different blocks of one row.
    ///
    /// # Safety
    /// No other thread may write or read these columns of row `r` during the call.
    pub unsafe fn set_cols(&self, r: usize, cols: Range<usize>, x: &[f32]) {
        let width = self.cols;
        assert!(r < self.rows && cols.end <= width && x.len() == cols.len());
        let at = r * width + cols.start;
        if self.want_f32 {
            self.f32s.slice_mut(at..at + x.len()).copy_from_slice(x);
        }
        if self.want_q8 {
            assert!(
                cols.start.is_multiple_of(32) && cols.len().is_multiple_of(32),
                "Q8 blocks of {cols:?}"
            );
            let q = self.q8.slice_mut(at..at + x.len());
            let b0 = at / 32;
            let nb = x.len() / 32;
            let d = self.q8_d.slice_mut(b0..b0 + nb);
            let s = self.q8_s.slice_mut(b0..b0 + nb);
            let sum = self.q8_sum.slice_mut(b0..b0 + nb);
            for b in 0..nb {
                let (dv, total) = quantize_q8(
                    &x[b * 32..(b + 1) * 32],
                    (&mut q[b * 32..(b + 1) * 32]).try_into().unwrap(),
                );
                d[b] = f16::from_f32(dv).to_f32();
                s[b] = f16::from_f32(dv * total as f32).to_f32();
                sum[b] = total;
            }
        }
        if self.want_q8k {
            assert!(
                cols.start.is_multiple_of(256) && cols.len().is_multiple_of(256),
                "Q8K blocks of {cols:?}"
            );
            let q = self.k8.slice_mut(at..at + x.len());
            let (b0, nb) = (at / 256, x.len() / 256);
            let d = self.k8_d.slice_mut(b0..b0 + nb);
            let s16 = self.k8_sum16.slice_mut(at / 16..at / 16 + x.len() / 16);
            let s32 = self.k8_sum32.slice_mut(at / 32..at / 32 + x.len() / 32);
            for b in 0..nb {
                let xs = &x[b * 256..(b + 1) * 256];
                let qs = &mut q[b * 256..(b + 1) * 256];
                d[b] = quantize_q8k(xs, qs.try_into().unwrap());
                for j in 0..16 {
                    s16[b * 16 + j] = qs[j * 16..(j + 1) * 16].iter().map(|&v| v as i32).sum();
                }
                for j in 0..8 {
                    s32[b * 8 + j] = s16[b * 16 + 2 * j] + s16[b * 16 + 2 * j + 1];
                }
            }
        }
    }
}

/// Below this largest magnitude, or at infinity, a block is quantized by the scalar
/// formulas ([`quantize_q8_exact`], [`quantize_q8k_exact`]): there a scale's reciprocal can
/// overflow (Q8K's -127 / max does below 127 / f32::MAX) and the values need Rust's
/// saturating float-to-int conversion, which is one scalar instruction per value and was
/// most of the time these loops took. Real activations are never this small.
const FAST_AMAX: f32 = 1e-30;

/// ggml's quantize_row_q8_1 for one block: d = amax / 127 (the caller stores it as f16),
/// q = round(x / d), halves away from zero. Returns (d, the sum of q).
fn quantize_q8(xs: &[f32], q: &mut [i8; 32]) -> (f32, i32) {
    let amax = abs_max(xs);
    if !(FAST_AMAX..f32::INFINITY).contains(&amax) {
        return quantize_q8_exact(xs, amax, q);
    }
    let dv = amax / 127.0;
    let id = 1.0 / dv;
    let mut total = 0i32;
    for (o, &v) in q.iter_mut().zip(xs) {
        let r = (v * id).round();
        // NaN converts to 0, as `as` converts it.
        let r = if r.is_nan() { 0.0 } else { r };
        // SAFETY: |v| ≤ amax, so |v · id| ≤ 127 (1 + 2⁻²³)³ with dv normal and id finite:
        // r is an integer in [-127, 127], which the conversion represents exactly.
        let qi = unsafe { r.to_int_unchecked::<i32>() };
        *o = qi as i8;
        total += qi;
    }
    (dv, total)
}

/// [`quantize_q8`] value by value, for every largest magnitude `amax` of `xs`.
fn quantize_q8_exact(xs: &[f32], amax: f32, q: &mut [i8; 32]) -> (f32, i32) {
    let dv = amax / 127.0;
    let id = if dv != 0.0 { 1.0 / dv } else { 0.0 };
    let mut total = 0i32;
    for (o, &v) in q.iter_mut().zip(xs) {
        let qi = (v * id).round() as i32;
        *o = qi as i8;
        total += qi;
    }
    (dv, total)
}

/// ggml's quantize_row_q8_K for one block: the value of largest magnitude maps to -127 (the
/// first such value: its sign sets the scale's), halves to even. Returns the scale.
fn quantize_q8k(xs: &[f32], q: &mut [i8; 256]) -> f32 {
    let amax = abs_max(xs);
    if !(FAST_AMAX..f32::INFINITY).contains(&amax) {
        return quantize_q8k_exact(xs, amax, q);
    }
    let max = xs.iter().copied().find(|v| v.abs() == amax).unwrap_or(0.0);
    let iscale = -127.0 / max;
    for (o, &v) in q.iter_mut().zip(xs) {
        let r = (iscale * v).round_ties_even();
        let r = if r.is_nan() { 0.0 } else { r };
        // SAFETY: |v| ≤ |max| and |iscale| ≤ 127 / FAST_AMAX is finite, so r is an integer
        // in [-127, 127] (the `min(127)` of the exact formula never binds here).
        *o = unsafe { r.to_int_unchecked::<i32>() } as i8;
    }
    1.0 / iscale
}

/// [`quantize_q8k`] value by value, for every largest magnitude `amax` of `xs`.
fn quantize_q8k_exact(xs: &[f32], amax: f32, q: &mut [i8; 256]) -> f32 {
    if amax == 0.0 {
        q.fill(0);
        return 0.0;
    }
    let max = xs.iter().copied().find(|v| v.abs() == amax).unwrap_or(0.0);
    let iscale = -127.0 / max;
    for (o, &v) in q.iter_mut().zip(xs) {
        *o = ((iscale * v).round_ties_even() as i32).min(127) as i8;
    }
    1.0 / iscale
}

/// The largest magnitude in `xs` (0 if none), NaN ignored: as a fold of `f32::max` from 0,
/// but over eight lanes so that it vectorizes (a maximum does not depend on the order).
fn abs_max(xs: &[f32]) -> f32 {
    // `if a > m` rather than `max`: the same result (NaN never wins, `m` is never NaN) in one
    // vector instruction.
    let keep = |m: f32, a: f32| if a > m { a } else { m };
    let mut lanes = [0f32; 8];
    let mut chunks = xs.chunks_exact(8);
    for c in &mut chunks {
        for (m, &v) in lanes.iter_mut().zip(c) {
            *m = keep(*m, v.abs());
        }
    }
    let rest = chunks
        .remainder()
        .iter()
        .fold(0f32, |m, v| keep(m, v.abs()));
    lanes.iter().fold(rest, |m, &a| keep(m, a))
}

#[cfg(test)]
mod tests;
