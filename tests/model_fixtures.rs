//! The engine's modules against the PyTorch reference: weights, inputs and float64 outputs written
//! by `train/duethoi_train/fixtures.py` (layout in tests/fixtures/models/README.md), on both
//! backends.

mod common;

use std::collections::HashMap;
use std::path::PathBuf;

use common::{assert_close, gpu};
use duethoi::diffusion::{Sampler, SamplingPlan, Schedule};
use duethoi::models::{DualFormer, ModelConfig, PointNet2, SlotPresence, INITIAL_NOISE_STREAM};
use duethoi::{CpuBackend, HostTensor, WeightFile, WeightLoader};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/models")).join(name)
}

/// Every `in.*` / `out.*` tensor of a case file of tests/fixtures/models.
fn case(name: &str) -> HashMap<String, HostTensor> {
    case_file(fixture(&format!("{name}.io.safetensors")))
}

/// The shipped weights' case (`train/duethoi_train/shipped_fixture.py`), apart from the fixtures of
/// `fixtures.py`.
fn shipped_case() -> HashMap<String, HostTensor> {
    case_file(PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/shipped/shipped_ddim.io.safetensors"
    )))
}

fn case_file(path: PathBuf) -> HashMap<String, HostTensor> {
    let file = WeightFile::open(path).unwrap();
    let names: Vec<(String, Vec<usize>)> =
        file.tensors().map(|e| (e.name.to_string(), e.shape.to_vec())).collect();
    let mut loader = WeightLoader::new(&file);
    let out = names.into_iter().map(|(n, s)| (n.clone(), loader.take(&n, &s))).collect();
    loader.finish().unwrap();
    out
}

fn with_weights<T>(stem: &str, build: impl FnOnce(&mut WeightLoader<'_>, &ModelConfig) -> T) -> T {
    let file = WeightFile::open(fixture(&format!("{stem}.weights.safetensors"))).unwrap();
    let config: ModelConfig = file.config_as().unwrap();
    let mut loader = WeightLoader::new(&file);
    let built = build(&mut loader, &config);
    loader.finish().unwrap();
    built
}

fn contact_features(c: &HashMap<String, HostTensor>) -> HostTensor {
    let p = &c["in.contact_prob"];
    p.clone().reshape(&[p.shape()[0], p.shape()[1], 1]).unwrap()
}

fn pointnet_matches<B: duethoi::pointnet::PointCloudOps>(b: &B) {
    let c = case("pointnet2");
    let got = with_weights("pointnet2", |l, cfg| {
        let m = PointNet2::load(b, l, "pointnet2", &cfg.pointnet, 1).unwrap();
        b.to_host(
            &m.forward(b, &b.upload(&c["in.points"]).unwrap(), &b.upload(&c["in.features"]).unwrap())
                .unwrap(),
        )
        .unwrap()
    });
    // f32 engine vs float64 reference through three small GELU MLPs.
    assert_close(&format!("PointNet++ on {}", b.name()), &got, &c["out.global"], 1e-5, 1e-4);
}

fn dual_matches<B: duethoi::pointnet::PointCloudOps>(b: &B, stem: &str) {
    let c = case(stem);
    let got = with_weights(stem, |l, cfg| {
        let m = DualFormer::load(b, l, "dual", cfg).unwrap();
        let object = m
            .object_feature(b, &b.upload(&c["in.points"]).unwrap(), &b.upload(&contact_features(&c)).unwrap())
            .unwrap();
        assert_close(
            &format!("{stem} object feature"),
            &b.to_host(&object).unwrap(),
            &c["out.object_feature"],
            1e-5,
            1e-4,
        );
        let cond = m
            .condition(b, &b.upload(&c["in.text"]).unwrap(), &object, &b.upload(&c["in.art_ref"]).unwrap())
            .unwrap();
        let presence = SlotPresence::new(b, &c["in.key_mask"], cfg.mani.latent).unwrap();
        let x0 = m.denoise(
            b,
            &b.upload(&c["in.x_t"]).unwrap(),
            &b.upload(&c["in.t"]).unwrap(),
            &cond,
            Some(&presence),
        );
        b.to_host(&x0.unwrap()).unwrap()
    });
    // Two DualBlocks deep; the absent entries of x_t hold values of scale 50 that must not leak.
    assert_close(&format!("{stem} x̂0 on {}", b.name()), &got, &c["out.x0_hat"], 2e-5, 1e-4);
}

/// Where a sampling case's DualFormer comes from.
enum DualWeights {
    /// `tests/fixtures/models/dual.weights.safetensors`.
    Fixture,
    /// The shipped whole-model file (its other modules are left in the file).
    Shipped,
}

/// How close a sample must come to the reference: `(atol, rtol)` on the standardised sample and
/// on the de-standardised one.
struct SampleTolerance {
    standardised: (f32, f32),
    raw: (f32, f32),
}

#[allow(clippy::too_many_arguments)]
fn ddim_matches<B: duethoi::pointnet::PointCloudOps + duethoi::diffusion::DiffusionOps>(
    b: &B,
    stem: &str,
    weights: DualWeights,
    sampler: Sampler,
    steps: usize,
    seed: u64,
    guidance: f32,
    tolerance: SampleTolerance,
) {
    let c = match weights {
        DualWeights::Fixture => case(stem),
        DualWeights::Shipped => shipped_case(),
    };
    let run = |l: &mut WeightLoader<'_>, cfg: &ModelConfig| {
        let m = DualFormer::load(b, l, "dual", cfg).unwrap();
        let plan = SamplingPlan::new(&Schedule::cosine(steps).unwrap(), sampler).unwrap();
        assert_close("plan coefficients", &plan.table(), &c["out.coefficients"], 1e-6, 1e-5);
        let object = m
            .object_feature(b, &b.upload(&c["in.points"]).unwrap(), &b.upload(&contact_features(&c)).unwrap())
            .unwrap();
        let text = b.upload(&c["in.text"]).unwrap();
        let zero_text = b.upload(&HostTensor::zeros(c["in.text"].shape())).unwrap();
        let cond = m.condition(b, &text, &object, &b.upload(&c["in.art_ref"]).unwrap()).unwrap();
        let uncond = m.condition(b, &zero_text, &object, &b.upload(&c["in.art_ref"]).unwrap()).unwrap();
        let presence = SlotPresence::new(b, &c["in.key_mask"], cfg.mani.latent).unwrap();
        let x_t = b.randn(c["in.x_T"].shape(), seed, INITIAL_NOISE_STREAM).unwrap();
        let x = m
            .sample(
                b,
                x_t.clone(),
                &plan,
                &cond,
                Some(&uncond),
                guidance,
                Some(&presence),
                &[seed],
                &mut |_| {},
            )
            .unwrap();
        let x = b.mul(&x, &b.upload(&presence_entries(&c, cfg.mani.latent)).unwrap()).unwrap();
        let raw = m.destandardise(b, &x).unwrap();
        (b.to_host(&x).unwrap(), b.to_host(&raw).unwrap(), b.to_host(&x_t).unwrap(), cfg.mani.latent)
    };
    let (sample, raw, x_t, token) = match weights {
        DualWeights::Fixture => with_weights("dual", run),
        DualWeights::Shipped => {
            let file =
                WeightFile::open(duethoi::weights::default_dir().join(duethoi::pipeline::DEFAULT_MODEL_FILE))
                    .unwrap();
            let config: ModelConfig = file.config_as().unwrap();
            run(&mut WeightLoader::new(&file), &config)
        }
    };
    // The engine's x_T is the fixture's (same Philox numbers, device rounding of log/cos).
    assert_close("x_T", &x_t, &c["in.x_T"], 1e-5, 1e-5);
    let (atol, rtol) = tolerance.standardised;
    assert_close(&format!("{stem} sample on {}", b.name()), &sample, &c["out.sample"], atol, rtol);
    let present = presence_entries(&c, token);
    let raw_present: Vec<f32> = raw.data().iter().zip(present.data()).map(|(v, p)| v * p).collect();
    let want_present: Vec<f32> =
        c["out.sample_raw"].data().iter().zip(present.data()).map(|(v, p)| v * p).collect();
    let raw_present = HostTensor::new(raw.shape(), raw_present).unwrap();
    let want_present = HostTensor::new(raw.shape(), want_present).unwrap();
    let (atol, rtol) = tolerance.raw;
    assert_close(&format!("{stem} de-standardised sample"), &raw_present, &want_present, atol, rtol);
}

/// The key mask spread over each slot's entries (the fixture's hand tokens are 6 wide).
fn presence_entries(c: &HashMap<String, HostTensor>, token: usize) -> HostTensor {
    let m = &c["in.key_mask"];
    let widths = duethoi::models::slot_widths(token);
    let data: Vec<f32> = m
        .data()
        .chunks_exact(5)
        .flat_map(|r| r.iter().zip(widths).flat_map(|(&p, w)| std::iter::repeat_n(p, w)))
        .collect();
    HostTensor::new(&[m.shape()[0], m.shape()[1], widths.iter().sum()], data).unwrap()
}

#[test]
fn pointnet2_matches_the_reference_on_cpu_and_gpu() {
    pointnet_matches(&CpuBackend::new());
    if let Some(g) = gpu() {
        pointnet_matches(g);
    }
}

#[test]
fn dualformer_matches_the_reference_in_every_variant() {
    for stem in ["dual", "dual_flattened", "dual_slot_heads"] {
        dual_matches(&CpuBackend::new(), stem);
        if let Some(g) = gpu() {
            dual_matches(g, stem);
        }
    }
}

/// A few guided model evaluations deep, each ~1e-5; the DDIM update is a contraction.
const FEW_STEPS: SampleTolerance = SampleTolerance { standardised: (1e-4, 1e-3), raw: (1e-4, 1e-3) };

#[test]
fn guided_ddim_and_ddpm_runs_match_the_reference() {
    let cases = [
        ("dual_ddim", Sampler::Ddim { steps: 4 }, 1000, 20260101, 2.0),
        ("dual_ddpm", Sampler::Ddpm, 3, 7, 1.5),
    ];
    for (stem, sampler, steps, seed, g) in cases {
        ddim_matches(&CpuBackend::new(), stem, DualWeights::Fixture, sampler, steps, seed, g, FEW_STEPS);
        if let Some(gpu) = gpu() {
            ddim_matches(gpu, stem, DualWeights::Fixture, sampler, steps, seed, g, FEW_STEPS);
        }
    }
}

/// One full guided DDIM sample of the shipped weights (50 steps, guidance 2.5: the engine's
/// defaults) against the float64 reference from the same Philox noise
/// (`train/duethoi_train/shipped_fixture.py`: the fixture laptop, two real prompts, the shipped
/// ContactVAE's Ĉ and ArtPlanner's γ̄).
fn shipped_matches<B: duethoi::pointnet::PointCloudOps + duethoi::diffusion::DiffusionOps>(b: &B) {
    // 100 evaluations of the trained network in f32 (float16 weights widened, as the reference
    // widens them) against float64; the differences grow through the guided steps.
    let tolerance = SampleTolerance { standardised: (2e-3, 1e-2), raw: (2e-3, 1e-2) };
    let (steps, seed, guidance) = (50, 20261220, 2.5);
    ddim_matches(
        b,
        "shipped_ddim",
        DualWeights::Shipped,
        Sampler::Ddim { steps },
        1000,
        seed,
        guidance,
        tolerance,
    );
}

#[test]
fn shipped_weights_sample_matches_the_reference() {
    shipped_matches(&CpuBackend::new());
    if let Some(g) = gpu() {
        shipped_matches(g);
    }
}

fn vaes_match<B: duethoi::pointnet::PointCloudOps>(b: &B) {
    use duethoi::models::{ArtPlanner, ContactVae, ManiVae};
    let up = |t: &HostTensor| b.upload(t).unwrap();
    let host = |t: &_| b.to_host(t).unwrap();
    // One or two small MLPs (art: after PointNet++) in f32 against float64.
    let (atol, rtol) = (2e-5, 1e-4);

    let c = case("contact");
    with_weights("contact", |l, cfg| {
        let m = ContactVae::load(b, l, "contact", cfg).unwrap();
        let labels = c["in.contact"].clone().reshape(&[2, 64, 1]).unwrap();
        let q = m.encode(b, &up(&c["in.points"]), &up(&labels), &up(&c["in.text"])).unwrap();
        assert_close("contact μ", &host(&q.mean), &c["out.mu"], atol, rtol);
        assert_close("contact log σ²", &host(&q.log_var), &c["out.logvar"], atol, rtol);
        let logits = m.decode_logits(b, &up(&c["in.points"]), &up(&c["in.z"]), &up(&c["in.text"])).unwrap();
        assert_close("contact logits", &host(&logits), &c["out.logits"], atol, rtol);
        assert_close("contact Ĉ", &host(&m.probabilities(b, &logits).unwrap()), &c["out.prob"], atol, rtol);
    });

    let c = case("art");
    with_weights("art", |l, cfg| {
        let m = ArtPlanner::load(b, l, "art", cfg).unwrap();
        let gamma_1: Vec<f32> = c["in.gamma"].data().chunks(cfg.frames).map(|r| r[0]).collect();
        let prob = contact_features(&c);
        let cond = m.condition(b, &up(&c["in.points"]), &up(&prob), &up(&c["in.text"]), &gamma_1).unwrap();
        assert_close("art c", &host(&cond), &c["out.cond"], atol, rtol);
        let p = m.prior(b, &cond).unwrap();
        assert_close("art prior μ", &host(&p.mean), &c["out.prior_mu"], atol, rtol);
        assert_close("art prior log σ²", &host(&p.log_var), &c["out.prior_logvar"], atol, rtol);
        let q = m.posterior(b, &up(&c["in.gamma"]), &cond).unwrap();
        assert_close("art posterior μ", &host(&q.mean), &c["out.posterior_mu"], atol, rtol);
        assert_close("art posterior log σ²", &host(&q.log_var), &c["out.posterior_logvar"], atol, rtol);
        assert_close(
            "art γ̄ (prior mean)",
            &host(&m.plan(b, &cond, None).unwrap()),
            &c["out.gamma_prior_mean"],
            atol,
            rtol,
        );
        assert_close(
            "art γ̄ (prior sample)",
            &host(&m.plan(b, &cond, Some(11)).unwrap()),
            &c["out.gamma_prior_sample"],
            atol,
            rtol,
        );
        assert_close(
            "art γ̄ (given z)",
            &host(&m.decode(b, &up(&c["in.z"]), &cond).unwrap()),
            &c["out.gamma_from_z"],
            atol,
            rtol,
        );
    });

    let c = case("mani");
    with_weights("mani", |l, cfg| {
        let m = ManiVae::load(b, l, "mani", cfg).unwrap();
        let r = up(&c["in.r"]);
        let g = m.object_feature(b, &up(&c["in.points"]), &r).unwrap();
        assert_close("mani g", &host(&g), &c["out.g"], atol, rtol);
        let q = m.encode(b, &up(&c["in.pose"]), &r, &g).unwrap();
        assert_close("mani μ", &host(&q.mean), &c["out.mu"], atol, rtol);
        assert_close("mani log σ²", &host(&q.log_var), &c["out.logvar"], atol, rtol);
        assert_close(
            "mani P̂",
            &host(&m.decode(b, &up(&c["in.z"]), &r, &g).unwrap()),
            &c["out.pose_hat"],
            atol,
            rtol,
        );
    });
}

#[test]
fn contact_art_and_mani_vaes_match_the_reference() {
    vaes_match(&CpuBackend::new());
    if let Some(g) = gpu() {
        vaes_match(g);
    }
}

fn refine_matches<B: duethoi::backend::Backend>(b: &B) {
    use duethoi::models::ProxiRefine;
    let c = case("refine");
    let up = |t: &HostTensor| b.upload(t).unwrap();
    with_weights("refine", |l, cfg| {
        let m = ProxiRefine::load(b, l, "refine", cfg).unwrap();
        let out = m
            .forward(
                b,
                &up(&c["in.r"]),
                &up(&c["in.pose"]),
                &up(&c["in.cue"]),
                &up(&c["in.obj"]),
                &up(&c["in.presence"]),
            )
            .unwrap();
        // Only present hands' outputs mean anything (sample 1 has no right hand).
        let keep = |t: HostTensor, width: usize| {
            let p = c["in.presence"].data();
            let data = t
                .data()
                .chunks(width)
                .zip(p)
                .flat_map(|(row, &pr)| row.iter().map(move |v| v * pr))
                .collect();
            HostTensor::new(t.shape(), data).unwrap()
        };
        // Two pre-LN blocks over 32 tokens: linear-layer and attention tolerances compounded.
        assert_close(
            &format!("refine R on {}", b.name()),
            &keep(b.to_host(&out.r).unwrap(), 3),
            &keep(c["out.r_ref"].clone(), 3),
            2e-5,
            1e-4,
        );
        assert_close(
            &format!("refine P on {}", b.name()),
            &keep(b.to_host(&out.pose).unwrap(), 96),
            &keep(c["out.pose_ref"].clone(), 96),
            2e-5,
            1e-4,
        );
    });
}

#[test]
fn proxi_refine_matches_the_reference() {
    refine_matches(&CpuBackend::new());
    if let Some(g) = gpu() {
        refine_matches(g);
    }
}

#[test]
fn the_paper_config_loads_and_runs() {
    use duethoi::models::ArtPlanner;
    use duethoi::nn::RandomParams;
    use duethoi::Backend;
    // `paper` is duethoi-small with 150 frames at 30 fps and a d = 512, 8-block, 8-head DualFormer
    // (docs/models.md).
    let file = WeightFile::open(duethoi::weights::default_dir().join("duethoi-small.safetensors")).unwrap();
    let mut cfg: ModelConfig = file.config_as().unwrap();
    cfg.name = "paper".into();
    cfg.frames = 150;
    cfg.fps = 30.0;
    cfg.dual.dim = 512;
    cfg.dual.blocks = 8;
    cfg.dual.heads = 8;
    let b = CpuBackend::new();
    let dual = DualFormer::load(&b, &mut RandomParams::new(1), "dual", &cfg).unwrap();
    assert_eq!(dual.width(), 48);
    let points = b.upload(&common::rand_tensor(&[1, cfg.points, 3], 1, 0.15)).unwrap();
    let contact = b.upload(&HostTensor::full(&[1, cfg.points, 1], 0.5)).unwrap();
    let object = dual.object_feature(&b, &points, &contact).unwrap();
    let text = b.upload(&common::rand_tensor(&[1, cfg.text_dim], 2, 0.05)).unwrap();
    let art = ArtPlanner::load(&b, &mut RandomParams::new(2), "art", &cfg).unwrap();
    let c_a = art.condition(&b, &points, &contact, &text, &[0.0]).unwrap();
    let gamma = art.plan(&b, &c_a, None).unwrap();
    assert_eq!(b.shape(&gamma), &[1, 150]);
    let cond = dual.condition(&b, &text, &object, &gamma).unwrap();
    let x = b.randn(&[1, 150, 48], 3, INITIAL_NOISE_STREAM).unwrap();
    let t = b.upload(&HostTensor::full(&[1], 999.0)).unwrap();
    let x0 = b.to_host(&dual.denoise(&b, &x, &t, &cond, None).unwrap()).unwrap();
    assert_eq!(x0.shape(), &[1, 150, 48]);
    assert!(x0.data().iter().all(|v| v.is_finite()));
}

// The suite again under DUETHOI_CPU_SIMD=avx2 and =baseline (tests/common: on_every_cpu_simd_level).
crate::on_every_cpu_simd_level!();
