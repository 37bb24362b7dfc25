//! Reuse of activation buffers between layers and passes.
//!
//! Each layer's output would otherwise be fresh memory, which the kernel
//! maps and zeroes page by page as it is first written (a tenth of a
//! view's time). A dropped [`Activations`](super::Activations) gives its
//! [`PooledBuffer`] to a process-wide [`BufferPool`]; the next layer that
//! fits in it takes it back, values left over.
//!
//! A buffer keeps every value it has ever held: a layer shorter than the
//! buffer sees only its own first floats, and the rest waits, still
//! initialised, for a longer layer. So a buffer can serve any shorter
//! request (a U-Net's sizes halve and double from layer to layer) and
//! never needs a tail zeroed when it serves a long one again.

use std::ops::{Deref, DerefMut};
use std::sync::Mutex;

/// The pool the activations share.
static POOL: Mutex<BufferPool> = Mutex::new(BufferPool::new());

/// The most floats the pool keeps (1 GiB).
const POOL_FLOATS: usize = 1 << 28;

/// The first `len` floats of a buffer that may hold more (from an earlier,
/// longer use); it reads and writes as a `[f32]` of `len` floats.
#[derive(Default)]
pub struct PooledBuffer {
    /// Every value the buffer holds, `len` or more.
    values: Vec<f32>,
    /// The floats in use.
    len: usize,
}

impl Deref for PooledBuffer {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.values[..self.len]
    }
}

impl DerefMut for PooledBuffer {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.values[..self.len]
    }
}

impl PartialEq for PooledBuffer {
    fn eq(&self, other: &Self) -> bool {
        **self == **other
    }
}

impl std::fmt::Debug for PooledBuffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        (**self).fmt(f)
    }
}

/// Where a taken buffer came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Source {
    /// Newly allocated: zeros, in pages the OS maps as they are written.
    Fresh,
    /// From the pool: values left over.
    Reused,
}

/// Buffers given back (each at its full length), for later requests.
#[derive(Debug)]
struct BufferPool {
    buffers: Vec<Vec<f32>>,
}

impl BufferPool {
    const fn new() -> BufferPool {
        BufferPool { buffers: Vec::new() }
    }

    /// A buffer of `len` floats: the shortest pooled one that holds as
    /// many (values left over), else a fresh one.
    fn take(&mut self, len: usize) -> (PooledBuffer, Source) {
        let best = (self.buffers.iter().enumerate())
            .filter(|(_, b)| b.len() >= len)
            .min_by_key(|(_, b)| b.len())
            .map(|(i, _)| i);
        match best {
            Some(i) => {
                let values = self.buffers.swap_remove(i);
                (PooledBuffer { values, len }, Source::Reused)
            }
            None => {
                let values = vec![0.0; len];
                (PooledBuffer { values, len }, Source::Fresh)
            }
        }
    }

    /// Keeps `buffer`'s values for a later request (or frees them when the
    /// pool is full).
    fn give(&mut self, buffer: PooledBuffer) {
        let values = buffer.values;
        if values.is_empty() {
            return;
        }
        let held: usize = self.buffers.iter().map(Vec::len).sum();
        if held + values.len() <= POOL_FLOATS {
            self.buffers.push(values);
        }
    }
}

/// A buffer of `len` floats from the shared pool, and whether it is
/// fresh: a fresh one holds zeros; a reused one, values left over.
pub(super) fn take_buffer(len: usize) -> (PooledBuffer, bool) {
    let (buffer, source) = POOL.lock().unwrap_or_else(|e| e.into_inner()).take(len);
    (buffer, source == Source::Fresh)
}

/// Returns a buffer to the shared pool.
pub(super) fn give_back(buffer: PooledBuffer) {
    POOL.lock().unwrap_or_else(|e| e.into_inner()).give(buffer);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Floats freshly allocated by one pass, and the most floats in use
    /// at once.
    struct PassFloats {
        fresh: usize,
        peak_in_use: usize,
    }

    /// One pass of a FuseNet-like network's requests (two encoder
    /// branches of four levels, each level's floats half the last's): per
    /// level and branch two convolutions, each output taken before its
    /// input is given back, the depth branch's second output given back
    /// once fused into the colour branch's, which is kept as the skip,
    /// then pooled to the next level; then per level an upsampled
    /// convolution and a second one, giving back the skip.
    fn fusenet_pass(pool: &mut BufferPool, full_floats: usize) -> PassFloats {
        let (mut fresh, mut in_use, mut peak_in_use) = (0, 0usize, 0);
        let mut take = |pool: &mut BufferPool, in_use: &mut usize, len: usize| {
            let (b, source) = pool.take(len);
            if source == Source::Fresh {
                fresh += len;
            }
            *in_use += len;
            peak_in_use = peak_in_use.max(*in_use);
            b
        };
        let give = |pool: &mut BufferPool, in_use: &mut usize, b: PooledBuffer| {
            *in_use -= b.len();
            pool.give(b);
        };
        let sizes: Vec<usize> = (0..4).map(|level| full_floats >> level).collect();
        let mut colour = take(pool, &mut in_use, sizes[0]);
        let mut depth = take(pool, &mut in_use, sizes[0]);
        let mut skips = Vec::new();
        for (level, &len) in sizes.iter().enumerate() {
            for _ in 0..2 {
                let c = take(pool, &mut in_use, len);
                give(pool, &mut in_use, std::mem::replace(&mut colour, c));
                let d = take(pool, &mut in_use, len);
                give(pool, &mut in_use, std::mem::replace(&mut depth, d));
            }
            if level + 1 < sizes.len() {
                let next = sizes[level + 1];
                let c = take(pool, &mut in_use, next);
                skips.push(std::mem::replace(&mut colour, c));
                let d = take(pool, &mut in_use, next);
                give(pool, &mut in_use, std::mem::replace(&mut depth, d));
            }
        }
        give(pool, &mut in_use, depth);
        for &len in sizes.iter().rev().skip(1) {
            let up = take(pool, &mut in_use, len);
            give(pool, &mut in_use, std::mem::replace(&mut colour, up));
            let second = take(pool, &mut in_use, len);
            give(pool, &mut in_use, std::mem::replace(&mut colour, second));
            give(pool, &mut in_use, skips.pop().expect("a skip per level"));
        }
        give(pool, &mut in_use, colour);
        assert_eq!(in_use, 0);
        PassFloats { fresh, peak_in_use }
    }

    #[test]
    fn a_pass_allocates_little_beyond_its_peak_and_a_repeated_pass_nothing() {
        let mut pool = BufferPool::new();
        let first = fusenet_pass(&mut pool, 1 << 16);
        // 1.29x the peak here, as a pool that lends the smallest buffer
        // that fits (but then zeroes a tail on every pass); one that lends
        // only buffers within a quarter of the size asked for: 1.875x.
        assert!(
            first.fresh * 10 <= first.peak_in_use * 13,
            "{} fresh floats for a peak of {}",
            first.fresh,
            first.peak_in_use
        );
        for pass in 2..=4 {
            assert_eq!(fusenet_pass(&mut pool, 1 << 16).fresh, 0, "pass {pass}");
        }
    }

    #[test]
    fn a_buffer_keeps_the_values_beyond_a_shorter_use() {
        let mut pool = BufferPool::new();
        pool.give(PooledBuffer {
            values: vec![1.0; 100],
            len: 100,
        });
        pool.give(PooledBuffer {
            values: vec![2.0; 98],
            len: 98,
        });
        // The shortest that holds the floats asked for.
        let (b, source) = pool.take(95);
        assert_eq!((b.len(), b[0], source), (95, 2.0, Source::Reused));
        pool.give(b);
        let (mut b, _) = pool.take(40);
        assert_eq!(b.len(), 40);
        b[39] = 5.0;
        pool.give(b);
        // The 98 floats are there again, the short use's write included.
        let (b, source) = pool.take(98);
        assert_eq!((b[39], b[40], b[97], source), (5.0, 2.0, 2.0, Source::Reused));
        let (b100, _) = pool.take(100);
        assert_eq!(b100[99], 1.0);
        // Longer than any: fresh zeros.
        let (long, source) = pool.take(101);
        assert_eq!((long[100], source), (0.0, Source::Fresh));
        drop((b, b100));
    }
}
