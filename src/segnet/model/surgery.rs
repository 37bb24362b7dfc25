//! Network surgery: new networks that begin by computing what a trained
//! one did — grown by encoder stages, widened (Net2Net), with a dead
//! pass-through revived, with a global-context module added — so a larger
//! network is tried without training from scratch.

use super::*;

impl Network {
    /// A deeper network grown from a trained one (fine-tuning with a larger
    /// receptive field): `arch` is `start`'s architecture with more stages
    /// appended. The start's encoder stages, decoder steps and classifier
    /// are copied; the new stages are freshly initialised (seeded), and the
    /// new decoder step that meets the start's bottleneck begins as a pass
    /// through, so the grown network first computes what the start did:
    /// its reduce module's batch-norm scale and shift are zero (it adds
    /// nothing until training gives it a scale, as in zero-initialised
    /// residual blocks), and its refine module is an identity convolution
    /// whose batch norm undoes the normalisation with the statistics of the
    /// start's bottleneck on the calibration batch `rgb`, `geo` (exact in
    /// inference mode, where the bottleneck, a sum of ReLU outputs, is
    /// never negative; close in training mode).
    pub fn grow(start: &Network, arch: ArchConfig, seed: u64, rgb: &Tensor, geo: &Tensor) -> Result<Network, String> {
        arch.validate()?;
        let old = start.arch.stages();
        if !arch.appends_stages_to(&start.arch) {
            return Err(refusal("grow", &start.arch, &arch, "append stages"));
        }
        let added = arch.stages() - old;
        let mut net = Network::new(arch, seed);
        for b in 0..2 {
            for s in 0..old {
                net.encoder[b][s] = start.encoder[b][s].clone();
            }
        }
        for (d, step) in start.decoder.iter().enumerate() {
            net.decoder[d + added] = step.clone();
        }
        net.classifier = start.classifier.clone();
        // The copied stages alone give the start's bottleneck.
        let (_, skips) = net.encode(rgb, geo);
        let x = &skips[old - 1];
        let [reduce, refine] = &mut net.decoder[added - 1];
        // Scale 0 and a small positive shift: the module outputs the
        // constant PASS_THROUGH_SHIFT, so its ReLU is on and passes the
        // gradient that makes the scale grow. (Scale and shift both 0 kill
        // it for good: ReLU(0) passes no gradient. The files grown before
        // this have such a dead module; `revive_pass_through` mends them.)
        reduce.bn.gamma.fill(0.0);
        reduce.bn.beta.fill(PASS_THROUGH_SHIFT);
        let c = refine.conv.cout;
        refine.conv.weight.fill(0.0);
        for ch in 0..c {
            refine.conv.weight[ch * c * 9 + ch * 9 + 4] = 1.0; // centre tap
        }
        for (ch, (mean, var)) in channel_stats(x).into_iter().enumerate() {
            // The refine module sees the skip plus the shift; its running
            // mean takes the shift back out.
            refine.bn.running_mean[ch] = mean + PASS_THROUGH_SHIFT;
            refine.bn.running_var[ch] = var;
            refine.bn.gamma[ch] = (var + BN_EPS).sqrt();
            refine.bn.beta[ch] = mean;
        }
        Ok(net)
    }

    /// Decoder steps whose first (reduce) module is dead: batch-norm scale
    /// and shift all zero, so it outputs ReLU(0) = 0 and passes no
    /// gradient, and the encoder stage below it never learns (what
    /// `grow` made before its pass-through had a shift).
    pub fn dead_reduce_modules(&self) -> Vec<usize> {
        self.decoder
            .iter()
            .enumerate()
            .filter(|(_, [reduce, _])| {
                reduce.bn.gamma.iter().all(|&g| g == 0.0) && reduce.bn.beta.iter().all(|&b| b == 0.0)
            })
            .map(|(d, _)| d)
            .collect()
    }

    /// Brings dead reduce modules (`dead_reduce_modules`) to life as
    /// `grow` now starts them: shift PASS_THROUGH_SHIFT, so the ReLU passes
    /// gradient, and the refine module that reads it takes the shift back
    /// out of its running mean (by the shift times the sum of each output
    /// channel's weights: exact away from the border, where zero padding
    /// drops taps, so the function moves there by about the shift).
    /// Returns the steps revived.
    pub fn revive_pass_through(&mut self) -> Vec<usize> {
        let dead = self.dead_reduce_modules();
        for &d in &dead {
            let [reduce, refine] = &mut self.decoder[d];
            reduce.bn.beta.fill(PASS_THROUGH_SHIFT);
            let per_out = refine.conv.cin * refine.conv.k * refine.conv.k;
            for (co, mean) in refine.bn.running_mean.iter_mut().enumerate() {
                let taps: f32 = refine.conv.weight[co * per_out..(co + 1) * per_out].iter().sum();
                *mean += PASS_THROUGH_SHIFT * taps;
            }
        }
        dead
    }

    /// A wider network made from a trained one (fine-tuning with more
    /// channels), computing the same function (Net2Net's "wider"
    /// operation): `arch` is `start`'s architecture with some widths
    /// larger. A widened stage keeps the start's channels and adds copies
    /// of randomly chosen ones (seeded): each copy takes its source's
    /// incoming weights and batch-norm parameters and statistics, so it
    /// computes the same activation, in training mode too; every layer that
    /// reads a copied channel splits the source's outgoing weight between
    /// the source and its copies in random shares that sum to one, so the
    /// sum it computes is unchanged while the copies get different
    /// gradients and drift apart (equal shares would keep them equal
    /// forever). One channel map per stage serves both branches, the
    /// fusion sum, the skip and the decoder at that resolution, so the
    /// element-wise sums add matching channels.
    pub fn widen(start: &Network, arch: ArchConfig, seed: u64) -> Result<Network, String> {
        arch.validate()?;
        if !arch.widens(&start.arch) {
            return Err(refusal(
                "widen",
                &start.arch,
                &arch,
                "have the same stages, none narrower, at least one wider,",
            ));
        }
        let mut rng = Rng::derived(seed, "segnet-widen", 0);
        let maps: Vec<ChannelMap> = start
            .arch
            .widths
            .iter()
            .zip(&arch.widths)
            .map(|(&old, &new)| ChannelMap::widened(old, new, &mut rng))
            .collect();
        let inputs = [
            ChannelMap::identity(arch.rgb_channels),
            ChannelMap::identity(arch.geometry_channels),
        ];
        let stages = arch.stages();
        let mut encoder: [Vec<Vec<ConvModule>>; 2] = [Vec::new(), Vec::new()];
        for (b, branch) in start.encoder.iter().enumerate() {
            for (s, stage) in branch.iter().enumerate() {
                let modules = stage
                    .iter()
                    .enumerate()
                    .map(|(j, m)| {
                        let from = match (s, j) {
                            (0, 0) => &inputs[b],
                            (_, 0) => &maps[s - 1],
                            _ => &maps[s],
                        };
                        m.widened(from, &maps[s], &mut rng)
                    })
                    .collect();
                encoder[b].push(modules);
            }
        }
        let decoder = start
            .decoder
            .iter()
            .enumerate()
            .map(|(d, [reduce, refine])| {
                let s = stages - 2 - d;
                [
                    reduce.widened(&maps[s + 1], &maps[s], &mut rng),
                    refine.widened(&maps[s], &maps[s], &mut rng),
                ]
            })
            .collect();
        let classifier = widen_conv(
            &start.classifier,
            &maps[0],
            &ChannelMap::identity(arch.classes),
            &mut rng,
        );
        Ok(Network {
            arch,
            encoder,
            context: None,
            decoder,
            classifier,
            packed: PackCache::default(),
        })
    }

    /// A trained network given a global-context module (fine-tuning with
    /// whole-input context): `arch` is `start`'s with `global_context`.
    /// Every layer is copied; the module's output layer starts at zero, so
    /// the network first computes what the start did, in training mode
    /// too, while its hidden layer starts random (seeded) so that the output
    /// layer's first gradients are not zero.
    pub fn add_global_context(start: &Network, arch: ArchConfig, seed: u64) -> Result<Network, String> {
        arch.validate()?;
        if !arch.adds_global_context_to(&start.arch) {
            return Err(refusal(
                "add a global-context module to",
                &start.arch,
                &arch,
                "set global_context (the start has none)",
            ));
        }
        let mut rng = Rng::derived(seed, "segnet-context", 0);
        let channels = arch.widths[arch.stages() - 1];
        Ok(Network {
            arch,
            context: Some(GlobalContext::new(channels, &mut super::he_draw(&mut rng))),
            ..start.clone()
        })
    }
}

/// Why `Network::grow` or `widen` (`verb`) refuses to turn `start` into
/// `arch`: the new architecture must `rule` and keep everything else.
fn refusal(verb: &str, start: &ArchConfig, arch: &ArchConfig, rule: &str) -> String {
    format!(
        "cannot {verb} widths {:?} ({} conv modules per stage, {} classes) into {:?} ({} per stage, {} classes): \
         the new architecture must {rule} and keep everything else",
        start.widths, start.convs_per_stage, start.classes, arch.widths, arch.convs_per_stage, arch.classes
    )
}

/// Where the channels of a widened layer come from (`Network::widen`).
struct ChannelMap {
    /// `source[j]`: the start's channel that new channel j copies.
    source: Vec<usize>,
    /// `copies[i]`: the new channels that copy the start's channel i
    /// (i itself first).
    copies: Vec<Vec<usize>>,
}

impl ChannelMap {
    fn identity(n: usize) -> ChannelMap {
        ChannelMap::from_source((0..n).collect(), n)
    }

    /// `old` channels kept, `new - old` copies of random ones added.
    fn widened(old: usize, new: usize, rng: &mut Rng) -> ChannelMap {
        let source = (0..new)
            .map(|j| if j < old { j } else { rng.below(old as u64) as usize })
            .collect();
        ChannelMap::from_source(source, old)
    }

    fn from_source(source: Vec<usize>, old: usize) -> ChannelMap {
        let mut copies = vec![Vec::new(); old];
        for (j, &i) in source.iter().enumerate() {
            copies[i].push(j);
        }
        ChannelMap { source, copies }
    }
}

impl ConvModule {
    fn widened(&self, inputs: &ChannelMap, outputs: &ChannelMap, rng: &mut Rng) -> ConvModule {
        let pick = |v: &[f32]| outputs.source.iter().map(|&o| v[o]).collect::<Vec<f32>>();
        ConvModule {
            conv: widen_conv(&self.conv, inputs, outputs, rng),
            bn: BatchNorm {
                gamma: pick(&self.bn.gamma),
                beta: pick(&self.bn.beta),
                running_mean: pick(&self.bn.running_mean),
                running_var: pick(&self.bn.running_var),
            },
        }
    }
}

/// A convolution reading `inputs`' channels and writing `outputs`': an
/// output copies its source's filter, and each input weight is split
/// between the input's copies in random shares that sum to one.
fn widen_conv(conv: &ConvWeights, inputs: &ChannelMap, outputs: &ChannelMap, rng: &mut Rng) -> ConvWeights {
    let taps = conv.k * conv.k;
    let (cin, cout) = (inputs.source.len(), outputs.source.len());
    let mut weight = vec![0.0f32; cout * cin * taps];
    let mut shares = Vec::new();
    for (co, &o) in outputs.source.iter().enumerate() {
        for (i, copies) in inputs.copies.iter().enumerate() {
            for t in 0..taps {
                let w = conv.weight[(o * conv.cin + i) * taps + t];
                shares.clear();
                shares.extend(copies.iter().map(|_| rng.uniform_f32(0.5, 1.5)));
                let total: f32 = shares.iter().sum();
                for (&ci, &share) in copies.iter().zip(&shares) {
                    weight[(co * cin + ci) * taps + t] = w * (share / total);
                }
            }
        }
    }
    ConvWeights {
        cin,
        cout,
        k: conv.k,
        weight,
        bias: conv
            .bias
            .as_ref()
            .map(|b| outputs.source.iter().map(|&o| b[o]).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segnet::loss::cross_entropy;
    use crate::segnet::model::test_util::*;
    /// A grown network first computes what its start did (inference mode),
    /// whatever batch calibrates it; the appended stage is really there.
    #[test]
    fn grown_network_starts_as_its_start() {
        let mut rng = Rng::new(9);
        let mut start = Network::new(small(), 4);
        randomise_batch_norm(&mut start, &mut rng);
        let deeper = ArchConfig {
            widths: vec![3, 4, 5, 6],
            ..small()
        };
        let (calib_rgb, calib_geo) = (
            random_input(&mut rng, 2, 3, 16, 24),
            random_input(&mut rng, 2, 2, 16, 24),
        );
        let grown = Network::grow(&start, deeper.clone(), 7, &calib_rgb, &calib_geo).expect("grows");
        assert_eq!(grown.arch.stages(), 4);
        assert_eq!(grown.decoder.len(), 3);
        assert!(grown.arch.receptive_field() > start.arch.receptive_field());
        let (rgb, geo) = (
            random_input(&mut rng, 1, 3, 32, 16),
            random_input(&mut rng, 1, 2, 32, 16),
        );
        let (a, scale) = assert_same_function(&start, &grown, &rgb, &geo, 1e-4);
        // Once the new reduce module has a scale, the new stage contributes.
        let mut live = grown.clone();
        live.decoder[0][0].bn.gamma.fill(1.0);
        let c = live.infer(&rgb, &geo);
        let moved = max_abs_diff(&a, &c);
        assert!(moved > 1e-3 * scale, "the appended stage changes nothing ({moved})");
        // And training reaches it: the pass-through's scale gets a gradient
        // at once, and after a few Adam steps so does the new encoder stage
        // (parameters 25 and 9: decoder step 0's reduce scale, the RGB
        // branch's stage-3 weights).
        let labels: Vec<u8> = (0..2 * 16 * 24).map(|_| rng.below(4) as u8).collect();
        let loss = |l: &Tensor| cross_entropy(l, &labels, &[1.0; 4]);
        let mut learning = grown.clone();
        let mut adam = crate::segnet::optim::Adam::default();
        let config = crate::segnet::optim::AdamConfig {
            lr: 1e-2,
            ..Default::default()
        };
        let norm = |g: &[f32]| g.iter().map(|v| v.abs()).sum::<f32>();
        for step in 0..3 {
            let (_, grads) = learning.train_step(&calib_rgb, &calib_geo, 1, step, loss);
            assert!(
                norm(&grads[25]) > 0.0,
                "step {step}: the pass-through's scale gets no gradient"
            );
            if step == 2 {
                assert!(norm(&grads[9]) > 0.0, "the new encoder stage gets no gradient");
            }
            adam.step(&config, &mut learning.parameters_mut(), &grads);
        }
        assert!(grown.dead_reduce_modules().is_empty());
        // Anything but appended stages is refused.
        for bad in [
            small(),
            ArchConfig {
                widths: vec![3, 5, 5, 6],
                ..small()
            },
            ArchConfig {
                convs_per_stage: 2,
                ..deeper.clone()
            },
            ArchConfig { classes: 3, ..deeper },
        ] {
            let err = Network::grow(&start, bad.clone(), 7, &calib_rgb, &calib_geo).expect_err("refused");
            assert!(err.contains("cannot grow"), "{bad:?}: {err}");
        }
    }

    /// A widened network computes what its start did, in inference and in
    /// training mode, yet its copied channels learn apart; anything but
    /// wider stages is refused.
    #[test]
    fn widened_network_computes_what_its_start_did() {
        let mut rng = Rng::new(11);
        let arch = ArchConfig {
            convs_per_stage: 2,
            ..small()
        };
        let mut start = Network::new(arch.clone(), 4);
        randomise_batch_norm(&mut start, &mut rng);
        let wider = ArchConfig {
            widths: vec![3, 7, 11],
            ..arch.clone()
        };
        let wide = Network::widen(&start, wider.clone(), 7).expect("widens");
        assert_eq!(wide.arch, wider);
        assert!(wide.parameter_count() > start.parameter_count());
        let (rgb, geo) = (
            random_input(&mut rng, 2, 3, 16, 24),
            random_input(&mut rng, 2, 2, 16, 24),
        );
        assert_same_function(&start, &wide, &rgb, &geo, 1e-5);
        // Training mode (batch statistics): the same loss.
        let labels: Vec<u8> = (0..2 * 16 * 24).map(|_| rng.below(4) as u8).collect();
        let loss = |l: &Tensor| cross_entropy(l, &labels, &[1.0; 4]);
        let (mut s_train, mut w_train) = (start.clone(), wide.clone());
        let (l_start, _) = s_train.train_step(&rgb, &geo, 1, 0, loss);
        let (l_wide, grads) = w_train.train_step(&rgb, &geo, 1, 0, loss);
        assert!((l_start - l_wide).abs() <= 1e-5 * l_start, "{l_start} vs {l_wide}");
        // Stage 1's first RGB module (parameter 7 is its batch-norm scale):
        // channel 4 onwards are copies, whose source has the same scale;
        // the random shares give them a different gradient.
        let gamma = &wide.encoder[0][1][0].bn.gamma;
        let grad = &grads[7];
        assert_eq!(grad.len(), 7);
        for copy in 4..7 {
            let source = (0..4).find(|&i| gamma[i] == gamma[copy]).expect("a copy has a source");
            let gap = (grad[copy] - grad[source]).abs();
            assert!(
                gap > 1e-3 * grad[source].abs().max(1e-6),
                "copy {copy} and source {source} get the same gradient {}",
                grad[copy]
            );
        }
        // The same seed widens the same way.
        assert_eq!(Network::widen(&start, wider.clone(), 7).unwrap(), wide);
        for bad in [
            arch.clone(),
            ArchConfig {
                widths: vec![3, 3, 11],
                ..arch.clone()
            },
            ArchConfig {
                widths: vec![3, 7, 11, 11],
                ..arch.clone()
            },
            ArchConfig {
                convs_per_stage: 1,
                ..wider.clone()
            },
            ArchConfig { classes: 3, ..wider },
        ] {
            let err = Network::widen(&start, bad.clone(), 7).expect_err("refused");
            assert!(err.contains("cannot widen"), "{bad:?}: {err}");
        }
    }

    /// A reduce module with batch-norm scale and shift 0 (what `grow` made
    /// before) is dead: no gradient reaches it or the stage below. Revived,
    /// it learns, and the function moves by about the pass-through shift.
    #[test]
    fn dead_pass_through_is_found_and_revived() {
        let mut rng = Rng::new(21);
        let mut start = Network::new(small(), 4);
        randomise_batch_norm(&mut start, &mut rng);
        let deeper = ArchConfig {
            widths: vec![3, 4, 5, 6],
            ..small()
        };
        let (rgb, geo) = (
            random_input(&mut rng, 2, 3, 16, 24),
            random_input(&mut rng, 2, 2, 16, 24),
        );
        let mut dead = Network::grow(&start, deeper, 7, &rgb, &geo).expect("grows");
        // As the old pass-through: shift 0; and a refine module that has
        // learnt (random weights), as in a trained file.
        dead.decoder[0][0].bn.beta.fill(0.0);
        for w in dead.decoder[0][1].conv.weight.iter_mut() {
            *w = rng.uniform_f32(-0.3, 0.3);
        }
        assert_eq!(dead.dead_reduce_modules(), vec![0]);
        let labels: Vec<u8> = (0..2 * 16 * 24).map(|_| rng.below(4) as u8).collect();
        let loss = |l: &Tensor| cross_entropy(l, &labels, &[1.0; 4]);
        let norm = |g: &[f32]| g.iter().map(|v| v.abs()).sum::<f32>();
        let (_, grads) = dead.clone().train_step(&rgb, &geo, 1, 0, loss);
        assert_eq!((norm(&grads[25]), norm(&grads[26]), norm(&grads[9])), (0.0, 0.0, 0.0));
        let mut revived = dead.clone();
        assert_eq!(revived.revive_pass_through(), vec![0]);
        assert!(revived.dead_reduce_modules().is_empty());
        assert!(revived.revive_pass_through().is_empty(), "a live module is left alone");
        let (_, grads) = revived.clone().train_step(&rgb, &geo, 1, 0, loss);
        assert!(norm(&grads[25]) > 0.0, "the revived scale gets no gradient");
        // The running mean takes the shift back out: equal in the
        // interior, and within a few shifts at the border.
        let (a, b) = (dead.infer(&rgb, &geo), revived.infer(&rgb, &geo));
        let worst = max_abs_diff(&a, &b);
        let scale = a.data.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(
            worst > 0.0 && worst <= 0.05 * scale,
            "revived network moved by {worst} (scale {scale})"
        );
    }

    /// A network given a global-context module computes what its start did
    /// (inference and training mode); once the module's output layer has
    /// weights, one pixel moves outputs beyond the convolutions' receptive
    /// field; anything but adding the module is refused.
    #[test]
    fn global_context_starts_as_its_start_and_sees_the_whole_input() {
        let mut rng = Rng::new(13);
        let mut start = Network::new(small(), 4);
        randomise_batch_norm(&mut start, &mut rng);
        let arch = ArchConfig {
            global_context: true,
            ..small()
        };
        let net = Network::add_global_context(&start, arch.clone(), 7).expect("adds the module");
        assert_eq!(net.parameter_count(), start.parameter_count() + 2 * (5 * 5 + 5));
        let (h, w) = (64, 64);
        let (rgb, geo) = (random_input(&mut rng, 2, 3, h, w), random_input(&mut rng, 2, 2, h, w));
        assert_same_function(&start, &net, &rgb, &geo, 1e-6);
        let labels: Vec<u8> = (0..2 * h * w).map(|_| rng.below(4) as u8).collect();
        let loss = |l: &Tensor| cross_entropy(l, &labels, &[1.0; 4]);
        let (l_start, _) = start.clone().train_step(&rgb, &geo, 1, 0, loss);
        let (l_net, grads) = net.clone().train_step(&rgb, &geo, 1, 0, loss);
        assert!((l_start - l_net).abs() <= 1e-6 * l_start, "{l_start} vs {l_net}");
        // The output layer learns first (the hidden layer's gradient goes
        // through it, zero at the start).
        let n = grads.len();
        assert!(
            grads[n - 2].iter().any(|g| g.abs() > 0.0),
            "no gradient for the output layer"
        );
        // With weights in the output layer, a pixel in one corner moves
        // the logits in the opposite corner, far outside the receptive
        // field of the convolutions (which the start respects).
        let mut live = net.clone();
        let g = live.context.as_mut().expect("has the module");
        for v in g.out_weight.iter_mut().chain(&mut g.out_bias) {
            *v = rng.uniform_f32(-0.5, 0.5);
        }
        let (r, patch) = (small().receptive_radius(), 8);
        assert!(r + patch < h, "the test image must exceed the receptive field ({r})");
        let one = |x: &Tensor| Tensor::from_vec(1, x.c, h, w, x.data[..x.c * h * w].to_vec());
        let (rgb1, geo1) = (one(&rgb), one(&geo));
        // A patch, not one pixel: pooling may drop a single pixel's change.
        let mut poked = rgb1.clone();
        for c in 0..3 {
            for y in 0..patch {
                for x in 0..patch {
                    poked.data[(c * h + y) * w + x] = rng.uniform_f32(-3.0, 3.0);
                }
            }
        }
        // The largest change of a logit beyond the patch's reach (a single
        // position may sit behind ReLUs that are off).
        let far_change = |net: &Network| {
            let (a, b) = (net.infer(&rgb1, &geo1), net.infer(&poked, &geo1));
            let mut most = 0.0f32;
            for c in 0..4 {
                for y in patch + r..h {
                    for x in patch + r..w {
                        most = most.max((a.at(0, c, y, x) - b.at(0, c, y, x)).abs());
                    }
                }
            }
            most
        };
        assert_eq!(far_change(&start), 0.0, "the start is local");
        let moved = far_change(&live);
        assert!(moved > 1e-4, "the context does not carry the patch ({moved})");
        // Anything else is refused: a start that has one, other widths, and
        // growing or widening into a network with the module.
        for (start_arch, bad) in [
            (arch.clone(), arch.clone()),
            (
                small(),
                ArchConfig {
                    widths: vec![3, 4, 6],
                    ..arch.clone()
                },
            ),
        ] {
            let from = Network::new(start_arch, 1);
            let err = Network::add_global_context(&from, bad.clone(), 7).expect_err("refused");
            assert!(err.contains("cannot add a global-context module"), "{bad:?}: {err}");
        }
        let deeper = ArchConfig {
            widths: vec![3, 4, 5, 6],
            ..arch.clone()
        };
        assert!(Network::grow(&start, deeper, 7, &rgb, &geo).is_err());
        let wider = ArchConfig {
            widths: vec![3, 4, 7],
            ..arch
        };
        assert!(Network::widen(&start, wider, 7).is_err());
    }
}
