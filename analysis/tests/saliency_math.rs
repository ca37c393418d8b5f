//! Integrated gradients and the importance measures against closed forms and hand-computed
//! values.

use candle_core::{Device, Tensor};
use keyest_analysis::saliency::{importance, integrated_gradients, saliency_g, Group};

/// F(x) = tanh(W x + b): ∂F_j/∂x_i = (1 − F_j²) W_ji, known in closed form.
fn net<'a>(w: &'a Tensor, b: &'a Tensor) -> impl Fn(&Tensor) -> candle_core::Result<Tensor> + 'a {
    move |x| x.matmul(&w.t()?)?.broadcast_add(b)?.tanh()
}

fn setup() -> (Tensor, Tensor, Tensor, Tensor) {
    let dev = Device::Cpu;
    let w = Tensor::new(&[[0.8f32, -0.5, 0.3], [0.2, 0.9, -0.7]], &dev).unwrap();
    let b = Tensor::new(&[0.1f32, -0.2], &dev).unwrap();
    let x = Tensor::new(&[[1.0f32, 0.5, -1.5], [-0.3, 2.0, 0.4]], &dev).unwrap();
    let base = x.zeros_like().unwrap();
    (w, b, x, base)
}

fn to2(t: &Tensor) -> Vec<Vec<f32>> {
    t.to_vec2().unwrap()
}

#[test]
fn one_step_attribution_is_input_times_closed_form_gradient() {
    let (w, b, x, base) = setup();
    // p = 1 evaluates the gradient at x itself.
    let a = integrated_gradients(net(&w, &b), &x, &base, 1).unwrap();
    let f = to2(&net(&w, &b)(&x).unwrap());
    let (wv, xv) = (to2(&w), to2(&x));
    for (j, aj) in a.iter().enumerate() {
        let aj = to2(aj);
        for t in 0..2 {
            for i in 0..3 {
                let expected = xv[t][i] * (1.0 - f[t][j] * f[t][j]) * wv[j][i];
                assert!(
                    (aj[t][i] - expected).abs() < 1e-5,
                    "output {j} sample {t} input {i}: {} vs {expected}",
                    aj[t][i]
                );
            }
        }
    }
}

#[test]
fn attributions_sum_to_the_output_change_as_p_grows() {
    let (w, b, x, base) = setup();
    let fx = to2(&net(&w, &b)(&x).unwrap());
    let f0 = to2(&net(&w, &b)(&base).unwrap());
    let gap = |p: usize| -> f32 {
        let a = integrated_gradients(net(&w, &b), &x, &base, p).unwrap();
        let mut worst = 0.0f32;
        for (j, aj) in a.iter().enumerate() {
            for (t, row) in to2(aj).iter().enumerate() {
                let total: f32 = row.iter().sum();
                worst = worst.max((total - (fx[t][j] - f0[t][j])).abs());
            }
        }
        worst
    };
    let (g5, g25, g400) = (gap(5), gap(25), gap(400));
    assert!(g25 < g5, "p = 25 ({g25}) must beat p = 5 ({g5})");
    assert!(g400 < g25, "p = 400 ({g400}) must beat p = 25 ({g25})");
    assert!(g400 < 5e-3, "completeness gap at p = 400: {g400}");
    assert!(
        g5 > 1e-3,
        "the test must be able to see a gap at p = 5: {g5}"
    );
}

#[test]
fn g_sums_absolute_attributions_over_outputs() {
    let dev = Device::Cpu;
    let a = vec![
        Tensor::new(&[[1.0f32, -2.0]], &dev).unwrap(),
        Tensor::new(&[[-0.5f32, 0.25]], &dev).unwrap(),
    ];
    assert_eq!(saliency_g(&a).unwrap(), vec![1.5, 2.25]);
}

fn group(name: &str, r: std::ops::Range<usize>, estimate: bool) -> Group {
    Group {
        name: name.into(),
        range: r,
        estimate,
    }
}

#[test]
fn grouping_and_normalization_match_a_hand_computed_example() {
    // Two samples × four inputs; groups: obs = {0}, velocity = {1, 2}, latent = {3}.
    let g = [4.0f32, 2.0, 0.0, 1.0, 0.0, 3.0, 1.0, 5.0];
    let groups = [
        group("obs", 0..1, false),
        group("velocity", 1..3, true),
        group("latent", 3..4, true),
    ];
    let r = importance(&g, 4, &groups).unwrap();
    // ε = 16 / 8 = 2; S_d = [2, 0, 0, 0 | 0, 1, 0, 3]; max 3; S = S_d / 3.
    assert!((r.epsilon - 2.0).abs() < 1e-12);
    let s = [2.0 / 3.0, 0.0, 0.0, 0.0, 0.0, 1.0 / 3.0, 0.0, 1.0];
    let element: Vec<f64> = (0..4).map(|i| s[i] + s[4 + i]).collect();
    for (a, b) in r.element.iter().zip(&element) {
        assert!((a - b).abs() < 1e-12, "{:?} vs {element:?}", r.element);
    }
    // I_o: obs 2/3, velocity (0 + 1/3) / 2 = 1/6, latent 1.
    let io = [2.0 / 3.0, 1.0 / 6.0, 1.0];
    let total: f64 = io.iter().sum();
    for (k, expected) in io.iter().enumerate() {
        assert!((r.group[k] - expected).abs() < 1e-12);
        assert!((r.relative[k] - expected / total).abs() < 1e-12);
    }
    // Over the estimates only: velocity 1/6 / (7/6), latent 1 / (7/6); obs 0.
    assert!((r.relative_estimates[0]).abs() < 1e-12);
    assert!((r.relative_estimates[1] - 1.0 / 7.0).abs() < 1e-12);
    assert!((r.relative_estimates[2] - 6.0 / 7.0).abs() < 1e-12);
    // Per sample: sample 0 has S only on obs → ι = (1, 0, 0); sample 1: obs 0, velocity 1/6,
    // latent 1 → (0, 1/7, 6/7).
    assert_eq!(r.per_sample[0].len(), 2);
    assert!((r.per_sample[0][0] - 1.0).abs() < 1e-12);
    assert!((r.per_sample[1][1] - 1.0 / 7.0).abs() < 1e-12);
    assert!((r.per_sample[2][1] - 6.0 / 7.0).abs() < 1e-12);
    // Sample 0 has no estimate saliency: left out of the estimates' distribution.
    assert_eq!(r.per_sample_estimates[1], vec![1.0 / 7.0]);
    assert_eq!(r.uninformative_samples, 0);
}

#[test]
fn bad_shapes_and_groups_are_refused_by_name() {
    let g = [1.0f32, 2.0, 3.0];
    let e = importance(&g, 2, &[group("a", 0..1, false)]).unwrap_err();
    assert!(e.to_string().contains("whole number"), "{e}");
    let e = importance(&g, 3, &[group("wide", 1..5, false)]).unwrap_err();
    assert!(e.to_string().contains("wide"), "{e}");
}

#[test]
fn nominal_baseline_puts_the_standing_height_on_the_base_height_estimate_only() {
    use keyest_analysis::saliency::{nominal_baseline, policy_groups};
    use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant};
    use keyest_proto::{frame, privileged};
    let weights = |v| PolicyWeights {
        model: ActorCritic::new(v, NetworkConfig::cpu(), 1, &Device::Cpu).unwrap(),
        frame_norm: RunningNorm::new(frame::DIM),
        privileged_norm: RunningNorm::new(privileged::DIM),
        policy_version: 0,
        control: None,
    };
    let full = weights(Variant::FullEst);
    let groups = policy_groups(&full);
    // A robot standing 6 cm under the reference height the field is centred on.
    let b = nominal_baseline(&full, 0.65);
    assert_eq!(b.len(), groups.last().unwrap().range.end);
    let height = groups.iter().find(|g| g.name == "base_height").unwrap();
    let scale = keyest_policy::Estimate::BaseHeight.field().scale;
    for (i, v) in b.iter().enumerate() {
        let want = if height.range.contains(&i) {
            (0.65 - privileged::BASE_HEIGHT_REFERENCE_M) * scale
        } else {
            0.0
        };
        assert!((v - want).abs() < 1e-6, "element {i}: {v}");
    }
    // Key2 estimates no base height: its nominal baseline is the zero one.
    assert!(nominal_baseline(&weights(Variant::Key2), 0.65)
        .iter()
        .all(|v| *v == 0.0));
}
