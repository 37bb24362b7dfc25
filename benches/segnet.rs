//! Network benchmark: `cargo bench --bench segnet` (`-- --quick`).
//! Forward passes of views (batch 1 and 8), training steps, and labelling
//! a 1025x1025 map three ways, with achieved GFLOP/s, for the reference
//! architecture (`ArchConfig::default()`) and the bundled models'
//! architectures (models/view-grow.toml, models/map-train.toml), or those
//! of `-- --config FILE` (repeatable) instead; `-- --forward-only` times
//! the view forward passes alone, `-- --train-only` the training steps
//! alone; `-- --no-reference` leaves out the reference architecture.

use std::time::Instant;

use viewmap::random::Rng;
use viewmap::segnet::file::{InputSpec, Metrics, Model, Task, TrainingRecord};
use viewmap::segnet::infer::{
    Input, label_map_single, label_map_sliding_window, label_map_tiled, predict_batch, sliding_window_cost,
};
use viewmap::segnet::loss::cross_entropy;
use viewmap::segnet::nhwc::Activations;
use viewmap::segnet::ops::Tensor;
use viewmap::segnet::train::TrainConfig;
use viewmap::segnet::{ArchConfig, Network};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn time_s(reps: usize, mut f: impl FnMut()) -> f64 {
    median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let reps = if quick { 3 } else { 7 };
    // `--forward-only`: view forward passes only (no training steps or maps).
    let forward_only = args.iter().any(|a| a == "--forward-only");
    // Each `--config FILE` adds its architecture; without any, the bundled
    // models' training configurations (the view network's last stage and
    // the map network's).
    let mut configs: Vec<(String, std::path::PathBuf)> = args
        .windows(2)
        .filter(|w| w[0] == "--config")
        .map(|w| (w[1].clone(), std::path::PathBuf::from(&w[1])))
        .collect();
    // `--train-only`: the training steps only.
    let train_only = args.iter().any(|a| a == "--train-only");
    if args.iter().any(|a| a == "--layers") {
        bench_layers(reps);
        return;
    }
    if configs.is_empty() {
        let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        configs = vec![
            ("bundled view network".into(), models.join("view-grow.toml")),
            ("bundled map network".into(), models.join("map-train.toml")),
        ];
    }
    // `--no-reference`: only the configurations' architectures.
    let mut archs = if args.iter().any(|a| a == "--no-reference") {
        Vec::new()
    } else {
        vec![("reference".to_string(), ArchConfig::default())]
    };
    for (name, path) in configs {
        match TrainConfig::load(&path) {
            Ok(c) => archs.push((name, c.arch)),
            Err(e) => eprintln!("{e}"),
        }
    }
    for (name, arch) in archs {
        println!("\n### {name} architecture\n");
        if train_only {
            bench_training(&Network::new(arch, 1), reps);
        } else {
            bench_arch(arch, reps, forward_only);
        }
    }
}

/// GFLOP/s of a 1024 x 1024 x 1024 sgemm by the `gemm` crate on all
/// threads (best of `reps`): the machine's own matrix multiply, in process.
/// (numpy's OpenBLAS, the yardstick, runs within a few per cent of
/// it; docs/performance.md has both.) The crate picks AVX2 + FMA kernels
/// at run time; its AVX-512 ones need its `x86-v4` feature, which this
/// build leaves off, so ours and the yardstick use the same instructions.
fn sgemm_gflops(reps: usize) -> f64 {
    let n = 1024usize;
    let a: Vec<f32> = (0..n * n).map(|i| (i % 7) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..n * n).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut c = vec![0.0f32; n * n];
    let best = (0..reps)
        .map(|_| {
            let t = Instant::now();
            // SAFETY: all three matrices are n x n, row-major.
            unsafe {
                gemm::gemm(
                    n,
                    n,
                    n,
                    c.as_mut_ptr(),
                    1,
                    n as isize,
                    false,
                    a.as_ptr(),
                    1,
                    n as isize,
                    b.as_ptr(),
                    1,
                    n as isize,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::Rayon(0),
                );
            }
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    2.0 * (n * n * n) as f64 / best / 1e9
}

/// The CPU's fused multiply-add peak on all threads, GFLOP/s: twelve
/// independent chains per thread (enough to cover the FMA latency on two
/// pipes), in 256-bit registers and, where the CPU has AVX-512, in 512-bit
/// ones. Where both give the same figure (AMD's Zen 4 runs a 512-bit FMA
/// as two 256-bit halves), AVX-512 adds no arithmetic throughput, only
/// registers and wider instructions. `None` without AVX2 + FMA.
#[cfg(target_arch = "x86_64")]
fn fma_peak_gflops() -> (Option<f64>, Option<f64>) {
    use std::arch::x86_64::*;
    const CHAINS: usize = 12;
    const STEPS: usize = 4_000_000;
    #[target_feature(enable = "avx2,fma")]
    unsafe fn chains256() -> f32 {
        let mut acc = [_mm256_set1_ps(1.0); CHAINS];
        let (b, c) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
        for _ in 0..STEPS {
            for x in acc.iter_mut() {
                *x = _mm256_fmadd_ps(*x, b, c);
            }
        }
        let mut s = _mm256_setzero_ps();
        for x in acc {
            s = _mm256_add_ps(s, x);
        }
        let mut out = [0f32; 8];
        // SAFETY: eight floats into an [f32; 8].
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
        out.iter().sum()
    }
    #[target_feature(enable = "avx512f")]
    unsafe fn chains512() -> f32 {
        let mut acc = [_mm512_set1_ps(1.0); CHAINS];
        let (b, c) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
        for _ in 0..STEPS / 2 {
            for x in acc.iter_mut() {
                *x = _mm512_fmadd_ps(*x, b, c);
            }
        }
        let mut s = _mm512_setzero_ps();
        for x in acc {
            s = _mm512_add_ps(s, x);
        }
        _mm512_reduce_add_ps(s)
    }
    let threads = rayon::current_num_threads();
    let flops = 2.0 * (STEPS * CHAINS * 8) as f64 * threads as f64;
    let run = |f: unsafe fn() -> f32| {
        (0..3)
            .map(|_| {
                let t = Instant::now();
                // SAFETY: each caller checked the features `f` needs.
                let sum: f32 = rayon::broadcast(|_| unsafe { f() }).into_iter().sum();
                std::hint::black_box(sum);
                flops / t.elapsed().as_secs_f64() / 1e9
            })
            .fold(0.0, f64::max)
    };
    let avx2 = (is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")).then(|| run(chains256));
    let avx512 = is_x86_feature_detected!("avx512f").then(|| run(chains512));
    (avx2, avx512)
}

#[cfg(not(target_arch = "x86_64"))]
fn fma_peak_gflops() -> (Option<f64>, Option<f64>) {
    (None, None)
}

/// `--layers`: each 3x3 layer shape of the bundled view network at
/// 240x320 by the direct kernel and by Winograd's F(2x2, 3x3), alternated.
fn bench_layers(reps: usize) {
    use viewmap::segnet::nhwc::{PackedConv, Store, WinogradConv};
    let mut rng = Rng::new(5);
    println!("| layer (cin -> cout at h x w) | GFLOP | direct | Winograd |");
    println!("| --- | --- | --- | --- |");
    let shapes = [
        (3, 8, 240, 320),
        (8, 8, 240, 320),
        (8, 16, 120, 160),
        (16, 16, 120, 160),
        (16, 32, 60, 80),
        (32, 32, 60, 80),
        (32, 64, 30, 40),
        (64, 64, 30, 40),
        (64, 128, 16, 20),
        (128, 128, 16, 20),
        (128, 64, 30, 40),
        (64, 32, 60, 80),
        (32, 16, 120, 160),
        (16, 8, 240, 320),
    ];
    for (cin, cout, h, w) in shapes {
        let x = Tensor::from_vec(
            1,
            cin,
            h,
            w,
            (0..cin * h * w).map(|_| rng.uniform_f32(-1.0, 1.0)).collect(),
        );
        let x = Activations::from_nchw(&x);
        let weight: Vec<f32> = (0..cout * cin * 9).map(|_| rng.uniform_f32(-0.1, 0.1)).collect();
        let scale = vec![1.0f32; cout];
        let shift = vec![0.01f32; cout];
        let direct = PackedConv::new(cin, cout, 3, &weight, &scale, &shift, Store::AffineRelu);
        let winograd = WinogradConv::new(cin, cout, &weight, &scale, &shift, Store::AffineRelu);
        let (mut td, mut tw) = (Vec::new(), Vec::new());
        for _ in 0..reps.max(5) {
            td.push(time_s(1, || {
                direct.apply(&x);
            }));
            tw.push(time_s(1, || {
                winograd.apply(&x);
            }));
        }
        let flops = 2.0 * 9.0 * (cin * cout * h * w) as f64;
        let (td, tw) = (median(td), median(tw));
        println!(
            "| {cin} -> {cout} at {h}x{w} | {:.3} | {:.2} ms = {:.0} GFLOP/s | {:.2} ms = {:.0} GFLOP/s |",
            flops / 1e9,
            td * 1e3,
            flops / td / 1e9,
            tw * 1e3,
            flops / tw / 1e9
        );
    }
}

/// Training steps (forward + backward, batch 8) of `net` at the full
/// 320x240 window and at the configurations' 160x120 (160x128 where the
/// stride is 16).
fn bench_training(net: &Network, reps: usize) {
    let arch = &net.arch;
    let mut rng = Rng::new(2);
    let stride = arch.stride();
    // Training windows as the configurations use them (160x120, or 160x128
    // where the stride is 16).
    for (tw, th) in [(320usize, 240usize), (160, 120usize.div_ceil(stride) * stride)] {
        let n = 8;
        let rgb_t = Tensor::from_vec(
            n,
            3,
            th,
            tw,
            (0..n * 3 * th * tw).map(|_| rng.uniform_f32(-1.0, 1.0)).collect(),
        );
        let geo_t = Tensor::from_vec(
            n,
            2,
            th,
            tw,
            (0..n * 2 * th * tw).map(|_| rng.uniform_f32(-1.0, 1.0)).collect(),
        );
        let labels: Vec<u8> = (0..n * th * tw).map(|i| (i % 4) as u8).collect();
        let mut tnet = net.clone();
        let ts = time_s(reps.min(3), || {
            let _ = tnet.train_step(&rgb_t, &geo_t, 0, 0, |l| cross_entropy(l, &labels, &[1.0; 4]));
        });
        let flops = 3.0 * arch.flops(th, tw) * n as f64;
        println!(
            "| training step, batch 8 at {tw}x{th} (forward + backward) | {:.2} s = {:.1} GFLOP/s |",
            ts,
            flops / ts / 1e9
        );
    }
}

fn bench_arch(arch: ArchConfig, reps: usize, forward_only: bool) {
    let net = Network::new(arch.clone(), 1);
    let model = Model {
        task: Task::View,
        network: net.clone(),
        input: InputSpec::for_task(Task::View),
        training: TrainingRecord::default(),
        metrics: Metrics::default(),
        calibration: None,
        splits: None,
    };
    let mut rng = Rng::new(1);
    let (w, h) = (320usize, 240usize);
    let rgb: Vec<[u8; 3]> = (0..w * h).map(|_| [rng.below(256) as u8; 3]).collect();
    let depth: Vec<f32> = (0..w * h).map(|_| rng.uniform_f32(0.2, 0.4)).collect();
    let img = Input {
        width: w,
        height: h,
        rgb: &rgb,
        geometry: &depth,
    };
    let f1 = arch.flops(h, w);
    let t1 = time_s(reps, || {
        predict_batch(&model, &[img]);
    });
    let imgs = vec![img; 8];
    let t8 = time_s(reps, || {
        predict_batch(&model, &imgs);
    }) / 8.0;
    println!(
        "viewmap network benchmark ({} threads), widths {:?}, {} conv modules per stage, {} parameters, receptive field {} (r = {})",
        rayon::current_num_threads(),
        arch.widths,
        arch.convs_per_stage,
        net.parameter_count(),
        arch.receptive_field(),
        arch.receptive_radius()
    );
    println!("| measurement | value |");
    println!("| --- | --- |");
    println!(
        "| view forward, batch 1, 240x320 ({:.2} GFLOP) | {:.1} ms = {:.1} GFLOP/s |",
        f1 / 1e9,
        t1 * 1e3,
        f1 / t1 / 1e9
    );
    println!(
        "| view forward, batch 8, per view | {:.1} ms = {:.1} GFLOP/s |",
        t8 * 1e3,
        f1 / t8 / 1e9
    );
    // The network alone on encoded inputs (logits, no softmax): the direct
    // NHWC kernels against the im2col + GEMM path they replaced, alternated.
    let rgb_v = Tensor::from_vec(1, 3, h, w, (0..3 * h * w).map(|_| rng.uniform_f32(-1.0, 1.0)).collect());
    let geo_v = Tensor::from_vec(1, 2, h, w, (0..2 * h * w).map(|_| rng.uniform_f32(-1.0, 1.0)).collect());
    let (rgb_a, geo_a) = (Activations::from_nchw(&rgb_v), Activations::from_nchw(&geo_v));
    let (mut direct, mut gemm_path) = (Vec::new(), Vec::new());
    for _ in 0..reps {
        direct.push(time_s(1, || {
            net.infer_nhwc(&rgb_a, &geo_a);
        }));
        gemm_path.push(time_s(1, || {
            net.infer_gemm(&rgb_v, &geo_v);
        }));
    }
    let (direct, gemm_path) = (median(direct), median(gemm_path));
    println!(
        "| network alone, batch 1: direct NHWC kernels / im2col + GEMM | {:.1} ms = {:.1} GFLOP/s / {:.1} ms = {:.1} GFLOP/s ({:.2}x) |",
        direct * 1e3,
        f1 / direct / 1e9,
        gemm_path * 1e3,
        f1 / gemm_path / 1e9,
        gemm_path / direct
    );
    // The yardstick in rounds: in each, the network (best of three passes)
    // and the sgemm (best of three) back to back, so both meet the same
    // minute of this machine's drifting speed; the ratio is per round.
    let rounds: Vec<(f64, f64)> = (0..reps)
        .map(|_| {
            let net_s = (0..3)
                .map(|_| {
                    time_s(1, || {
                        net.infer_nhwc(&rgb_a, &geo_a);
                    })
                })
                .fold(f64::INFINITY, f64::min);
            (f1 / net_s / 1e9, sgemm_gflops(3))
        })
        .collect();
    let ratios: Vec<f64> = rounds.iter().map(|(n, g)| n / g).collect();
    let (lo, hi) = ratios
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &r| (lo.min(r), hi.max(r)));
    let sgemm: Vec<f64> = rounds.iter().map(|r| r.1).collect();
    println!(
        "| yardstick: the gemm crate's sgemm, 1024², all threads, {} rounds | {:.1} GFLOP/s median (network alone, best of 3 in the same round: {:.2}x median, {:.2}–{:.2}x) |",
        rounds.len(),
        median(sgemm),
        median(ratios),
        lo,
        hi
    );
    let (fma256, fma512) = fma_peak_gflops();
    if let Some(peak) = fma256 {
        let wide = fma512.map_or(String::new(), |p| format!(", 512-bit {p:.1}"));
        println!(
            "| FMA peak, independent chains, all threads | 256-bit {peak:.1}{wide} GFLOP/s (network alone: {:.2}x of 256-bit) |",
            f1 / direct / 1e9 / peak
        );
    }
    if forward_only {
        return;
    }
    bench_training(&net, reps);
    let stride = arch.stride();
    let m = 1025usize;
    let rgb_m: Vec<[u8; 3]> = (0..m * m).map(|_| [rng.below(256) as u8; 3]).collect();
    let height: Vec<f32> = (0..m * m).map(|_| rng.uniform_f32(0.0, 0.05)).collect();
    let map_model = Model {
        task: Task::Map,
        input: InputSpec::for_task(Task::Map),
        ..model.clone()
    };
    let map = Input {
        width: m,
        height: m,
        rgb: &rgb_m,
        geometry: &height,
    };
    let reps_map = reps.min(3);
    let single = time_s(reps_map, || {
        label_map_single(&map_model, &map);
    });
    let tiled = time_s(reps_map, || {
        label_map_tiled(&map_model, &map, 512);
    });
    let sliding = time_s(reps_map, || {
        label_map_sliding_window(&map_model, &map, [320, 240]);
    });
    let r = arch.receptive_radius();
    let ratio = (240.0 * 320.0) / (((240 - 2 * r) * (320 - 2 * r)) as f64);
    let (windows, pixels) = sliding_window_cost(&map_model, m, m, [320, 240]);
    let padded = m.div_ceil(stride) * stride;
    let fm = arch.flops(padded, padded);
    println!(
        "| 1025x1025 map, one pass (exact) | {:.2} s = {:.1} GFLOP/s |",
        single,
        fm / single / 1e9
    );
    println!(
        "| 1025x1025 map, exact tiles of 512 + halo {} | {:.2} s |",
        r.div_ceil(stride) * stride,
        tiled
    );
    println!(
        "| 1025x1025 map, seed's sliding window 320x240, o = d - 2r ({windows} windows, {pixels} px) | {:.2} s |",
        sliding
    );
    println!(
        "| speed-up of one pass over the sliding window | {:.2}x (pixel ratio (240*320)/((240-2r)(320-2r)) = {:.2}, r = {r}) |",
        sliding / single,
        ratio
    );
}
