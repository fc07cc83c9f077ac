//! The training step's and the evaluation's fixed sizes. The trainer (`dha_koopman::train`,
//! `dha_koopman::eval`) allocates and splits its work by these, and the memory estimate
//! (`dha_proto::memory`) counts by the same ones: neither restates the other.

/// Decoder columns a chunk of a training batch would have if its windows shared no state
/// (windows times `2H + 1`). A training split's windows share many: a mini-cheetah chunk of 15
/// sorted windows decodes about 630 columns, so a layer's input and output stay in L2. Measured
/// by `dha bench train` (mini-cheetah DAE, bf16 windows/s; AMD EPYC Zen 4): 640 columns 1,595,
/// 960 columns 1,736, 1,280 columns 1,670; the synthetic sizes are the same at 640 and 960.
pub const CHUNK_COLUMNS: usize = 960;

/// Most gradient groups of a batch, hence most threads one step can use. The chunks of a batch
/// are summed in these groups in a fixed order, so a job's numbers never depend on its threads.
pub const MAX_GROUPS: usize = 8;

/// Windows of one evaluation task at most; a task holds at most `EVAL_WINDOWS + h` states.
pub const EVAL_WINDOWS: usize = 256;

/// Samples a work buffer's rows are rounded up to: with 64-byte-aligned buffers every row of
/// f32 starts on a cache line.
pub const ROW_SAMPLES: usize = 16;

/// Windows per chunk of a training step of up to `windows` windows of horizon `h`.
pub fn chunk_windows(windows: usize, h: usize) -> usize {
    (CHUNK_COLUMNS / (2 * h + 1)).clamp(1, windows.max(1))
}

/// Gradient groups of a step whose batch splits into `chunks` chunks.
pub fn groups(chunks: usize) -> usize {
    chunks.min(MAX_GROUPS)
}

/// The row length of a work buffer for `n` samples: `n` rounded up to [`ROW_SAMPLES`].
pub fn padded(n: usize) -> usize {
    n.next_multiple_of(ROW_SAMPLES)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_fit_the_column_budget() {
        assert_eq!(chunk_windows(1024, 2), 192);
        assert_eq!(chunk_windows(512, 30), 15);
        assert_eq!(chunk_windows(3, 2), 3);
        assert_eq!(chunk_windows(0, 2), 1);
        assert_eq!(chunk_windows(10, 10_000), 1);
        assert_eq!(groups(3), 3);
        assert_eq!(groups(100), MAX_GROUPS);
        assert_eq!(padded(17), 32);
        assert_eq!(padded(32), 32);
    }
}
