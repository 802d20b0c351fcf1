//! The whole pipeline, request to motion: shapes, finiteness, determinism, CPU vs GPU agreement
//! for a tiny config with random parameters, the shipped seed weights, ablations, placement, and
//! every bad request.

mod common;

use std::path::Path;
use std::sync::Arc;

use common::tiny_model::tiny_model;
use duethoi::diffusion::Sampler;
use duethoi::hand::{Side, NUM_OUTPUT_JOINTS};
use duethoi::object::library;
use duethoi::pipeline::{
    Hands, Model, ModelBackend, ModelBytes, ModelFiles, Motion, ObjectSource, Placement, Progress, Request,
    Stage, TEXT_WEIGHTS_FILE, TOKENIZER_FILE,
};
use duethoi::{Backend, CpuBackend, Error, GpuBackend, HostTensor};
use glam::{Quat, Vec3};

/// An articulated object with both hands, and a rigid one with the left hand alone.
fn requests() -> Vec<Request> {
    let mut laptop = Request::builtin("laptop", "open the laptop with both hands");
    laptop.sampler = Sampler::Ddim { steps: 3 };
    laptop.guidance = 2.0;
    laptop.initial_articulation = 0.3;
    laptop.seed = 11;
    let mut mug = Request::builtin("mug", "pick up the mug with the left hand");
    mug.sampler = Sampler::Ddim { steps: 2 };
    mug.hands = Hands::Left;
    mug.seed = 12;
    mug.betas_left[0] = 0.5;
    // The contact fit takes thresholded decisions (which hand touches, which digit straightens)
    // that a 1e-5 difference between backends may flip; these tests compare the model's own
    // output, and the fit has tests of its own (src/pipeline/fit.rs and the shipped-weights
    // test below).
    let mut requests = vec![laptop, mug];
    requests.iter_mut().for_each(|r| r.contact_fit = false);
    requests
}

/// Every number of a motion, in a fixed order, for comparisons.
fn flatten(m: &Motion) -> Vec<f32> {
    let mut out: Vec<f32> = m.object_states.iter().flat_map(|s| s.to_array()).collect();
    for hand in [&m.left, &m.right].into_iter().flatten() {
        out.extend(hand.wrist_m.iter().flat_map(|w| w.to_array()));
        out.extend(hand.poses.iter().flat_map(|p| p.to_rot6d()));
        out.extend(hand.joints_m.iter().flatten().flatten().flat_map(|j| j.to_array()));
    }
    out
}

fn check_well_formed(m: &Motion, request: &Request, frames: usize) {
    assert_eq!(m.frames(), frames);
    assert_eq!(m.fps, 20.0);
    assert_eq!(m.text, request.text);
    assert_eq!(m.seed, request.seed);
    for side in [Side::Left, Side::Right] {
        let hand = m.hand(side);
        assert_eq!(hand.is_some(), request.hands.has(side), "{side:?} hand presence");
        if let Some(hand) = hand {
            assert_eq!(&hand.betas, request.betas(side));
            assert_eq!(hand.wrist_m.len(), frames);
            assert_eq!(hand.poses.len(), frames);
            let joints = hand.joints_m.as_ref().expect("joints were asked for");
            assert_eq!(joints.len(), frames);
            for (j, w) in joints.iter().zip(&hand.wrist_m) {
                assert_eq!(j.len(), NUM_OUTPUT_JOINTS);
                // The forward places joint 0 at the wrist position T.
                assert!((j[0] - *w).length() < 1e-5, "joint 0 {} vs wrist {w}", j[0]);
            }
        }
    }
    let object = library::builtin(&m.object.name).unwrap();
    let range = object.joint_range();
    for s in &m.object_states {
        assert!(range.contains(s.articulation), "γ {} outside {range:?}", s.articulation);
        let r = s.rotation();
        assert!((r.determinant() - 1.0).abs() < 1e-5, "object rotation {r}");
    }
    let values = flatten(m);
    assert!(!values.is_empty() && values.iter().all(|v| v.is_finite()), "non-finite values in the motion");
}

fn generate_checked<B: ModelBackend>(b: &B) -> Vec<Motion> {
    let model = tiny_model(b, serde_json::json!({}));
    let requests = requests();
    let mut stages = Vec::new();
    let motions = model
        .generate_with_progress(b, &requests, &mut |p: Progress| stages.push((p.request, p.stage)))
        .unwrap();
    assert_eq!(motions.len(), 2);
    for (m, r) in motions.iter().zip(&requests) {
        check_well_formed(m, r, 8);
    }
    assert_eq!(
        stages.iter().filter(|(r, s)| *r == 0 && matches!(s, Stage::Denoising { .. })).count(),
        3,
        "one report per DDIM step"
    );
    assert_eq!(stages.last(), Some(&(1, Stage::Done)));
    // The same seed gives the identical motion on the backend, even batched differently.
    let again = model.generate(b, &requests[1..]).unwrap();
    assert_eq!(flatten(&again[0]), flatten(&motions[1]), "{}: generation is not deterministic", b.name());
    // Another seed gives another motion.
    let mut other = requests[0].clone();
    other.seed += 1;
    let other = model.generate(b, &[other]).unwrap();
    assert_ne!(flatten(&other[0]), flatten(&motions[0]), "the seed has no effect");
    motions
}

#[test]
fn cpu_motion_is_well_formed_and_deterministic() {
    generate_checked(&CpuBackend::new());
}

/// Generates the test requests on `g` and on the CPU and checks every motion value agrees to
/// `tol` absolute plus `tol` relative.
fn gpu_motion_matches_cpu_within(g: &GpuBackend, tol: f32) {
    let gpu = generate_checked(g);
    let cpu = generate_checked(&CpuBackend::new());
    for (g, c) in gpu.iter().zip(&cpu) {
        let (g, c) = (flatten(g), flatten(c));
        assert_eq!(g.len(), c.len());
        let beyond =
            g.iter().zip(&c).map(|(g, c)| (g - c).abs() - tol * c.abs()).fold(f32::NEG_INFINITY, f32::max);
        let worst = g.iter().zip(&c).map(|(g, c)| (g - c).abs()).fold(0.0f32, f32::max);
        eprintln!("GPU vs CPU motion: worst difference {worst}");
        assert!(beyond <= tol, "GPU and CPU motions differ by {beyond} beyond {tol} rel");
    }
}

#[test]
fn gpu_motion_matches_cpu() {
    let Some(g) = common::gpu() else { return };
    // Each op agrees to ~1e-5 (docs/engine.md). The pipeline chains a few guided DDIM steps
    // of DualFormer (guidance 2 doubles their differences), ManiVAE, Gram–Schmidt, the hand
    // forward and the proximity cues (both on their WGSL kernels on the GPU) and ProxiRefine
    // on values up to ~1.2; measured worst 4.1e-5 absolute (lavapipe), so 2e-4 abs + 2e-4
    // rel leaves a 5× margin for other devices.
    gpu_motion_matches_cpu_within(g, 2e-4);
}

#[test]
fn gpu_motion_with_f16_weights_stays_near_the_cpu_motion() {
    let Some(g) = common::gpu_f16() else { return };
    // Every linear weight rounded to f16 (relative error up to 2^-11 each) on the same path:
    // measured worst 6.4e-3 absolute (lavapipe), so 3e-2 abs + 3e-2 rel leaves a margin of
    // about 5×.
    gpu_motion_matches_cpu_within(g, 3e-2);
}

#[test]
fn the_gpu_sampler_submits_one_command_buffer_per_denoising_step() {
    if common::gpu().is_none() {
        return;
    }
    // A backend of its own: other tests submit on the shared one.
    let g = duethoi::GpuBackend::headless().unwrap();
    let model = tiny_model(&g, serde_json::json!({}));
    let mut request = requests().remove(0);
    // The tiny model's guided step is far below the 512 dispatches after which the pending
    // encoder is submitted anyway, so these steps would otherwise share one or two submissions.
    request.sampler = Sampler::Ddim { steps: 12 };
    // The submissions counted at each step's report, which comes once the step is recorded.
    let mut at_step = Vec::new();
    model
        .generate_with_progress(&g, &[request], &mut |p: Progress| {
            if let Stage::Denoising { .. } = p.stage {
                at_step.push(g.submissions());
            }
        })
        .unwrap();
    let per_step: Vec<usize> = at_step.windows(2).map(|w| w[1] - w[0]).collect();
    assert_eq!(per_step, vec![1; 11], "command buffers submitted by each of steps 2..=12");
}

#[test]
fn on_the_gpu_nothing_is_read_back_before_the_sample_and_a_known_few_after() {
    if common::gpu().is_none() {
        return;
    }
    // A backend of its own: other tests read back on the shared one.
    let g = duethoi::GpuBackend::headless().unwrap();
    let model = tiny_model(&g, serde_json::json!({}));
    // The laptop is articulated (ArtPlanner runs) and the request guided (both branches).
    let request = requests().remove(0);
    let start = g.read_backs();
    let mut at = Vec::new();
    model
        .generate_with_progress(&g, &[request], &mut |p: Progress| match p.stage {
            Stage::Sampling { .. } | Stage::Refining | Stage::Done => at.push(g.read_backs() - start),
            _ => {}
        })
        .unwrap();
    // Text embedding, contact map, articulation plan and conditions stay on the device; so do
    // the sample, the object track, ManiVAE's poses, the hand forward, the posed object, the
    // cues and ProxiRefine. The sample is read back once, with the finished wrists, poses and
    // joints (docs/pipeline.md, "What the GPU reads back").
    assert_eq!(at, vec![0, 0, 1], "read-backs when sampling starts, after the sample, at the end");
}

/// Requests for batching: three laptop requests of one kind (sampler, guidance, hands) with
/// their own seeds, texts and initial articulations, and the mug, of another kind, between them.
fn batchable_requests() -> Vec<Request> {
    let [laptop, mug]: [Request; 2] = requests().try_into().unwrap();
    let mut second = laptop.clone();
    second.seed = 21;
    second.text = "lift the laptop's lid".into();
    second.initial_articulation = 0.6;
    let mut third = laptop.clone();
    third.seed = 31;
    vec![laptop, mug, second, third]
}

/// Batched generation samples the laptop requests as one batch and the mug alone, gives the
/// motions in request order, each close to the request generated alone (the same noise, rows
/// of a larger matrix product), and with a batch of one is generation itself.
fn check_batched<B: ModelBackend>(b: &B) {
    let model = tiny_model(b, serde_json::json!({}));
    let requests = batchable_requests();
    let alone = model.generate(b, &requests).unwrap();
    let (mut sampled, mut delivered) = (Vec::new(), Vec::new());
    model
        .generate_batched_each(
            b,
            &requests,
            8,
            &mut |p: Progress| {
                if let Stage::Denoising { step: 1, .. } = p.stage {
                    sampled.push(p.request);
                }
            },
            &mut |i, _| {
                delivered.push(i);
                Ok(())
            },
        )
        .unwrap();
    // The laptop's three rows reach their first step together, then the mug.
    assert_eq!(sampled, vec![0, 2, 3, 1], "{}: the batches' order", b.name());
    assert_eq!(delivered, vec![0, 2, 3, 1], "{}: the motions' order", b.name());
    let batched = model.generate_batched(b, &requests, 8).unwrap();
    assert_eq!(batched.len(), requests.len());
    let (mut worst, mut largest) = (0.0f32, 0.0f32);
    for ((m, a), r) in batched.iter().zip(&alone).zip(&requests) {
        check_well_formed(m, r, 8);
        assert_eq!(m.text, r.text);
        let (m, a) = (flatten(m), flatten(a));
        assert_eq!(m.len(), a.len());
        worst = m.iter().zip(&a).map(|(m, a)| (m - a).abs() - 2e-4 * a.abs()).fold(worst, f32::max);
        largest = m.iter().zip(&a).map(|(m, a)| (m - a).abs()).fold(largest, f32::max);
    }
    eprintln!("{}: batched vs alone, largest difference {largest:e}", b.name());
    assert!(
        worst <= 2e-4,
        "{}: batched motions differ from unbatched ones by {worst} beyond 2e-4 rel",
        b.name()
    );
    assert_ne!(flatten(&batched[0]), flatten(&batched[3]), "two rows of a batch gave one motion");
    let single = model.generate_batched(b, &requests, 1).unwrap();
    for (s, a) in single.iter().zip(&alone) {
        assert_eq!(flatten(s), flatten(a), "{}: a batch of one is not plain generation", b.name());
    }
    assert!(model.generate_batched(b, &requests, 0).is_err(), "a batch of none was accepted");
}

#[test]
fn batched_generation_matches_generating_each_request_alone_on_the_cpu() {
    check_batched(&CpuBackend::new());
}

#[test]
fn batched_generation_matches_generating_each_request_alone_on_the_gpu() {
    let Some(g) = common::gpu() else { return };
    check_batched(g);
    // One evaluation a step for the batch: three 3-step laptop requests take as many
    // submissions together as one alone.
    let g = duethoi::GpuBackend::headless().unwrap();
    let model = tiny_model(&g, serde_json::json!({}));
    let laptops: Vec<Request> = batchable_requests()
        .into_iter()
        .filter(|r| matches!(&r.object, ObjectSource::Builtin(n) if n == "laptop"))
        .collect();
    assert_eq!(laptops.len(), 3);
    let count = |f: &dyn Fn()| {
        let (before, reads) = (g.submissions(), g.read_backs());
        f();
        (g.submissions() - before, g.read_backs() - reads)
    };
    let one = count(&|| {
        model.generate_batched(&g, &laptops[..1], 8).unwrap();
    });
    let three = count(&|| {
        model.generate_batched(&g, &laptops, 8).unwrap();
    });
    let apart = count(&|| {
        model.generate_batched(&g, &laptops, 1).unwrap();
    });
    eprintln!(
        "(submissions, read-backs): one request {one:?}, three batched {three:?}, three apart {apart:?}"
    );
    let ((_, one_reads), (three, three_reads), (apart, apart_reads)) = (one, three, apart);
    assert!(three < apart, "batching three requests submitted {three} times, apart {apart}");
    assert!(three + 2 * 3 <= apart, "the batch's steps were not shared: {three} vs {apart}");
    // Every row's sample with its finished hands: one read-back for the batch as for one
    // request, one each apart.
    assert_eq!(
        (one_reads, three_reads, apart_reads),
        (1, 1, 3),
        "read-backs: one, three batched, three apart"
    );
}

/// [`Model::skinned_hands`] of each motion, downloaded: (joints, vertices).
fn skinned<B: ModelBackend>(b: &B, model: &Model<B>, motions: &[Motion]) -> Vec<(HostTensor, HostTensor)> {
    motions
        .iter()
        .map(|m| {
            let s = model.skinned_hands(b, m).unwrap();
            let hands = [&m.left, &m.right].iter().filter(|h| h.is_some()).count();
            assert_eq!(s.sides.len(), hands);
            assert_eq!(&b.shape(&s.tensors.joints_m)[..3], &[m.frames(), hands, NUM_OUTPUT_JOINTS]);
            (b.to_host(&s.tensors.joints_m).unwrap(), b.to_host(&s.tensors.vertices_m).unwrap())
        })
        .collect()
}

#[test]
fn skinned_hands_agree_with_the_motion_and_across_backends() {
    let cpu = CpuBackend::new();
    let model = tiny_model(&cpu, serde_json::json!({}));
    let motions = model.generate(&cpu, &requests()).unwrap();
    let on_cpu = skinned(&cpu, &model, &motions);
    for (m, (joints, _)) in motions.iter().zip(&on_cpu) {
        // The motion's joints came from the same forward before the placement moved them.
        let want: Vec<f32> = (0..m.frames())
            .flat_map(|f| {
                [&m.left, &m.right].into_iter().flatten().flat_map(move |h| {
                    h.joints_m.as_ref().unwrap()[f].iter().flat_map(|j| j.to_array()).collect::<Vec<_>>()
                })
            })
            .collect();
        common::assert_close(
            "skinned joints",
            joints,
            &HostTensor::new(joints.shape(), want).unwrap(),
            1e-5,
            1e-5,
        );
    }
    let Some(g) = common::gpu() else { return };
    let gpu_model = tiny_model(g, serde_json::json!({}));
    for (m, (joints, vertices)) in motions.iter().zip(&on_cpu) {
        let s = gpu_model.skinned_hands(g, m).unwrap();
        // The vertices stay on the device in a buffer a host renderer can bind.
        assert!(s.tensors.vertices_m.buffer().size() as usize >= 4 * vertices.numel());
        assert!(s.tensors.vertices_m.buffer().usage().contains(wgpu::BufferUsages::STORAGE));
        // The hand forward's tolerance (docs/engine.md).
        common::assert_close("GPU joints", &g.to_host(&s.tensors.joints_m).unwrap(), joints, 2e-6, 1e-6);
        common::assert_close(
            "GPU vertices",
            &g.to_host(&s.tensors.vertices_m).unwrap(),
            vertices,
            2e-6,
            1e-6,
        );
    }
}

#[test]
fn ablated_models_run_without_their_modules() {
    let b = CpuBackend::new();
    let full = tiny_model(&b, serde_json::json!({})).generate(&b, &requests()[..1]).unwrap();
    for ablation in ["no_contact", "no_art", "no_refine"] {
        let model = tiny_model(&b, serde_json::json!({ ablation: true }));
        let motion = model.generate(&b, &requests()[..1]).unwrap();
        check_well_formed(&motion[0], &requests()[0], 8);
        assert_ne!(flatten(&motion[0]), flatten(&full[0]), "{ablation} changed nothing");
    }
}

/// [`Model::generate_on_device`] of the test requests (the laptop placed on a table) against
/// [`Model::generate`]: the same motion in the model's frame, under the request's placement, with
/// the object's vertices posed per frame; a request that asks for the contact fit is refused.
fn check_device_motion<B: ModelBackend>(b: &B) {
    let model = tiny_model(b, serde_json::json!({}));
    let mut requests = requests();
    requests[0].placement = Placement::on_table(Vec3::new(0.4, 0.75, -0.2), 0.8);
    let close = |what: &str, a: Vec3, want: Vec3| {
        assert!((a - want).length() < 2e-5, "{}: {what} {a} vs {want}", b.name());
    };
    for request in &requests {
        let motion = model.generate(b, std::slice::from_ref(request)).unwrap().remove(0);
        let kept = model.generate_on_device(b, request).unwrap();
        let t = request.placement.transform();
        assert_eq!(kept.placement, t);
        let host = |x: &B::Tensor| b.to_host(x).unwrap();
        let (track, wrist, pose) = (host(&kept.object_track), host(&kept.wrist_m), host(&kept.pose_rot6d));
        let (joints, vertices) = (host(&kept.hands.joints_m), host(&kept.hands.vertices_m));
        let frames = motion.frames();
        let hands = kept.sides.len();
        assert_eq!(track.shape(), &[frames, 10]);
        assert_eq!(vertices.shape()[..2], [frames, hands]);
        let object = library::builtin(&motion.object.name).unwrap();
        let posed = host(&kept.object_vertices_m);
        let per_frame = posed.shape()[1];
        assert_eq!(posed.shape(), &[frames, per_frame, 3]);
        let (mut n, mut faces) = (0, 0);
        for f in 0..frames {
            let state =
                duethoi::object::ObjectState::from_array(track.data()[10 * f..][..10].try_into().unwrap());
            let placed = &motion.object_states[f];
            close("object translation", t.transform_point3(state.translation), placed.translation);
            assert!((state.articulation - placed.articulation).abs() < 1e-6);
            // The posed vertices are the motion's posed meshes, base first.
            let mut at = 0;
            for (_, mesh) in object.posed_meshes(placed) {
                for p in &mesh.positions {
                    let v = Vec3::from_slice(&posed.data()[3 * (f * per_frame + at)..][..3]);
                    close("object vertex", t.transform_point3(v), *p);
                    at += 1;
                }
                if f == 0 {
                    faces += mesh.faces.len();
                }
            }
            n = at;
        }
        assert_eq!(n, per_frame);
        assert_eq!(kept.object_triangles.len(), faces);
        assert!(kept.object_triangles.iter().flatten().all(|&v| (v as usize) < per_frame));
        for (h, &side) in kept.sides.iter().enumerate() {
            let hand = motion.hand(side).unwrap();
            for f in 0..frames {
                let at = f * hands + h;
                close(
                    "wrist",
                    t.transform_point3(Vec3::from_slice(&wrist.data()[3 * at..][..3])),
                    hand.wrist_m[f],
                );
                let j = &joints.data()[at * NUM_OUTPUT_JOINTS * 3..][..NUM_OUTPUT_JOINTS * 3];
                for (k, want) in hand.joints_m.as_ref().unwrap()[f].iter().enumerate() {
                    close("joint", t.transform_point3(Vec3::from_slice(&j[3 * k..][..3])), *want);
                }
                // The finger joints are the motion's; the global orient is turned by the placement.
                let p = &pose.data()[96 * at..][..96];
                let want = hand.poses[f].to_rot6d();
                assert!(p[6..].iter().zip(&want[6..]).all(|(a, w)| (a - w).abs() < 1e-5));
                let orient = duethoi::geometry::rotation::rot6d_to_matrix(p[..6].try_into().unwrap());
                let placed = request.placement.rotation_matrix() * orient;
                assert!(
                    placed.abs_diff_eq(hand.poses[f].rotations()[0], 1e-5),
                    "{}: global orient",
                    b.name()
                );
            }
        }
    }
    let mut fitted = requests[0].clone();
    fitted.contact_fit = true;
    match model.generate_on_device(b, &fitted) {
        Err(Error::InvalidRequest { field: "contact_fit", .. }) => {}
        Err(other) => panic!("a request for the contact fit kept on the device: {other}"),
        Ok(_) => panic!("a request for the contact fit was kept on the device"),
    }
}

#[test]
fn a_motion_kept_on_the_cpu_is_the_generated_motion_in_the_model_frame() {
    check_device_motion(&CpuBackend::new());
}

#[test]
fn a_motion_kept_on_the_gpu_is_the_generated_motion_and_nothing_is_read_back() {
    let Some(g) = common::gpu() else { return };
    check_device_motion(g);
    // A backend of its own: other tests read back on the shared one.
    let g = GpuBackend::headless().unwrap();
    let model = tiny_model(&g, serde_json::json!({}));
    let request = requests().remove(0);
    let before = g.read_backs();
    let kept = model.generate_on_device(&g, &request).unwrap();
    assert_eq!(g.read_backs(), before, "generating on the device read back");
    // The vertices are storage buffers a host renderer can bind.
    for t in [&kept.hands.vertices_m, &kept.object_vertices_m] {
        assert!(t.buffer().usage().contains(wgpu::BufferUsages::STORAGE));
        assert!(t.buffer().size() as usize >= 4 * t.shape().iter().product::<usize>());
    }
    // Every tensor's elements start at 0 of its buffer: none is a view of a split.
    let tensors = [
        &kept.object_track,
        &kept.object_vertices_m,
        &kept.wrist_m,
        &kept.pose_rot6d,
        &kept.hands.joints_m,
        &kept.hands.vertices_m,
    ];
    for t in tensors {
        assert!(!t.is_view(), "a {:?} tensor of the device motion is a view", t.shape());
        assert_eq!(t.row_layout().offset, 0);
    }
}

#[test]
fn placement_moves_the_whole_scene_rigidly() {
    let b = CpuBackend::new();
    let model = tiny_model(&b, serde_json::json!({}));
    let mut request = requests().remove(0);
    let canonical = model.generate(&b, std::slice::from_ref(&request)).unwrap().remove(0);
    let placement = Placement::on_table(Vec3::new(0.4, 0.75, -0.2), 0.8);
    request.placement = placement;
    let placed = model.generate(&b, &[request]).unwrap().remove(0);
    assert_eq!(placed.object.placement, placement);
    let t = placement.transform();
    let close = |a: Vec3, b: Vec3| (a - b).length() < 1e-5;
    for (p, c) in placed.object_states.iter().zip(&canonical.object_states) {
        assert!(close(p.translation, t.transform_point3(c.translation)));
        assert!(p.rotation().abs_diff_eq(placement.rotation_matrix() * c.rotation(), 1e-5));
        assert_eq!(p.articulation, c.articulation);
    }
    let (ph, ch) = (placed.right.as_ref().unwrap(), canonical.right.as_ref().unwrap());
    for i in 0..placed.frames() {
        assert!(close(ph.wrist_m[i], t.transform_point3(ch.wrist_m[i])));
        let (pj, cj) = (&ph.joints_m.as_ref().unwrap()[i], &ch.joints_m.as_ref().unwrap()[i]);
        assert!(pj.iter().zip(cj).all(|(p, c)| close(*p, t.transform_point3(*c))));
        assert_eq!(ph.poses[i].rotations()[1..], ch.poses[i].rotations()[1..]);
    }
}

#[test]
fn the_shipped_weights_open_the_laptop_with_both_hands() {
    // The README's prompt with the trained file and the shipped rig: both hands take part, the
    // lid opens, a hand is on the laptop while it moves and none goes into it, and another seed
    // gives another motion.
    let b = CpuBackend::new();
    let model = Model::load(&b, &ModelFiles::default()).unwrap();
    assert_eq!(model.config().name, "duethoi-small");
    let request = |seed| {
        let mut r = Request::builtin("laptop", "open the laptop with both hands");
        r.seed = seed;
        r
    };
    let motions = model.generate(&b, &[request(0), request(1)]).unwrap();
    let laptop = library::builtin("laptop").unwrap();
    let hands = duethoi::hand::HandModel::load(ModelFiles::default().hand_rig).unwrap();
    for (seed, motion) in motions.iter().enumerate() {
        check_well_formed(motion, &request(seed as u64), 64);
        let m = duethoi::metrics::measure_motion(motion, &laptop, &hands).unwrap();
        assert_eq!(m.hands, [true, true], "seed {seed}");
        assert!(m.travel > 0.35, "seed {seed}: the lid opens by {} rad only", m.travel);
        // With the contact fit: a hand on the laptop whenever it moves, and no hand deep inside.
        assert_eq!(m.moving_unsupported, 0, "seed {seed}: the laptop moves with no hand on it: {m:?}");
        assert!(m.moving_in_contact * 10 >= m.moving_frames * 9, "seed {seed}: {m:?}");
        let mut depths = m.contact_depths_m.clone();
        depths.sort_by(f32::total_cmp);
        let p95 = depths[(depths.len() * 95 / 100).min(depths.len() - 1)];
        assert!(p95 <= 0.005, "seed {seed}: in-contact depth p95 {p95} m");
    }
    // The fit keeps the model's object track and changes the hands.
    let mut raw = request(0);
    raw.contact_fit = false;
    let raw = model.generate(&b, &[raw]).unwrap().remove(0);
    assert_eq!(raw.object_states, motions[0].object_states);
    assert_ne!(raw.right, motions[0].right, "the contact fit changed nothing");
    let wrist = |m: &Motion| m.right.as_ref().unwrap().wrist_m.clone();
    let gap =
        wrist(&motions[0]).iter().zip(wrist(&motions[1])).map(|(a, b)| a.distance(b)).fold(0.0, f32::max);
    assert!(gap > 0.01, "seeds 0 and 1 give the same right wrist track (within {gap} m)");
}

/// The three shipped files read into memory (as a browser page fetches them).
fn shipped_bytes() -> ModelBytes {
    let files = ModelFiles::default();
    let read = |p: &Path| std::fs::read(p).unwrap();
    ModelBytes {
        model: read(&files.model),
        text_weights: read(&files.text_dir.join(TEXT_WEIGHTS_FILE)),
        tokenizer: read(&files.text_dir.join(TOKENIZER_FILE)),
        hand_rig: read(&files.hand_rig),
    }
}

#[test]
fn a_model_loaded_from_memory_generates_what_the_files_do_and_bad_bytes_are_named() {
    let b = CpuBackend::new();
    let from_files = Model::load(&b, &ModelFiles::default()).unwrap();
    let from_memory = Model::from_memory(&b, shipped_bytes()).unwrap();
    let mut request = Request::builtin("laptop", "open the laptop with both hands");
    request.sampler = Sampler::Ddim { steps: 4 };
    request.seed = 5;
    let a = from_files.generate(&b, std::slice::from_ref(&request)).unwrap();
    let m = from_memory.generate(&b, &[request]).unwrap();
    assert_eq!(a[0].to_json(), m[0].to_json());
    // Each file's bytes, truncated or swapped, is an error that names the file it stands for.
    let cases: [(&str, Box<dyn Fn(&mut ModelBytes)>); 4] = [
        ("duethoi-small.safetensors", Box::new(|x| x.model.truncate(100))),
        ("minilm-l6-v2.safetensors", Box::new(|x| x.text_weights.truncate(7))),
        ("tokenizer.json", Box::new(|x| x.tokenizer = b"{not json".to_vec())),
        ("duethoi_right.safetensors", Box::new(|x| x.hand_rig = x.text_weights.clone())),
    ];
    for (name, spoil) in cases {
        let mut bytes = shipped_bytes();
        spoil(&mut bytes);
        let err = Model::from_memory(&b, bytes).err().expect("spoiled bytes fail").to_string();
        assert!(err.contains(name), "{name}: {err}");
    }
}

#[test]
fn missing_model_files_are_named() {
    let b = CpuBackend::new();
    let files = ModelFiles::in_dir(Path::new("/nonexistent/weights"));
    let err = Model::load(&b, &files).err().expect("no files");
    let text = err.to_string();
    for name in ["duethoi-small.safetensors", "text", "duethoi_right.safetensors"] {
        assert!(text.contains(name), "{text}");
    }
}

fn request_error(model: &Model<CpuBackend>, request: Request) -> (usize, &'static str, String) {
    let mut batch = requests();
    batch.insert(1, request);
    match model.generate(&CpuBackend::new(), &batch) {
        Err(Error::InvalidRequest { index, field, message }) => (index, field, message),
        other => panic!("expected an invalid request, got {:?}", other.map(|m| m.len())),
    }
}

#[test]
fn bad_requests_are_refused_naming_the_request_and_field() {
    let b = CpuBackend::new();
    let model = tiny_model(&b, serde_json::json!({}));
    let base = || Request::builtin("laptop", "open the laptop");
    let cases: Vec<(Request, &str, &str)> = vec![
        (Request::builtin("toaster", "toast"), "object", "no built-in object is called 'toaster'"),
        (Request { text: String::new(), ..base() }, "text", "empty"),
        (Request { text: "open ".repeat(300), ..base() }, "text", "256"),
        (Request { frames: Some(0), ..base() }, "frames", "1 to"),
        (Request { frames: Some(1 << 40), ..base() }, "frames", "1 to"),
        (Request { frames: Some(64), ..base() }, "frames", "exactly 8"),
        (Request { sampler: Sampler::Ddim { steps: 0 }, ..base() }, "sampler", "1 to 1000"),
        (Request { sampler: Sampler::Ddim { steps: 1001 }, ..base() }, "sampler", "1 to 1000"),
        (Request { guidance: f32::NAN, ..base() }, "guidance", "NaN"),
        (Request { guidance: -1.0, ..base() }, "guidance", "[0, 100]"),
        (Request { initial_articulation: 7.0, ..base() }, "initial_articulation", "joint range"),
        (Request { initial_articulation: f32::INFINITY, ..base() }, "initial_articulation", "joint range"),
        (
            Request { initial_articulation: 0.1, ..Request::builtin("mug", "lift the mug") },
            "initial_articulation",
            "rigid",
        ),
        (Request { betas_right: [f32::NAN; 10], ..base() }, "betas", "right hand"),
        (
            Request { placement: Placement { translation_m: Vec3::NAN, rotation: Quat::IDENTITY }, ..base() },
            "placement",
            "not finite",
        ),
        (
            Request {
                placement: Placement {
                    translation_m: Vec3::ZERO,
                    rotation: Quat::from_xyzw(0.0, 0.0, 0.0, 2.0),
                },
                ..base()
            },
            "placement",
            "unit quaternion",
        ),
    ];
    for (request, field, needle) in cases {
        let (index, got_field, message) = request_error(&model, request);
        assert_eq!((index, got_field), (1, field), "{message}");
        assert!(message.contains(needle), "{field}: {message:?} lacks {needle:?}");
    }
    assert_eq!(model.generate(&b, &[]).unwrap().len(), 0);
}

#[test]
fn user_objects_are_accepted_as_loaded() {
    let b = CpuBackend::new();
    let model = tiny_model(&b, serde_json::json!({}));
    let object = Arc::new(library::builtin("drawer").unwrap());
    let mut request = Request::new(ObjectSource::Object(object), "pull the drawer open");
    request.sampler = Sampler::Ddim { steps: 1 };
    request.hands = Hands::Right;
    request.joints = false;
    let motion = model.generate(&b, &[request]).unwrap().remove(0);
    assert_eq!(motion.object.origin, duethoi::pipeline::ObjectOrigin::User);
    assert!(motion.left.is_none() && motion.right.as_ref().unwrap().joints_m.is_none());
}

#[test]
fn mismatched_weight_files_are_refused_with_what_is_wrong() {
    let b = CpuBackend::new();
    let dir = duethoi::weights::default_dir();
    // A hand rig where the model file belongs, and a model file whose config says one thing and
    // whose tensors another (the tiny fixture's DualFormer weights under the small config).
    let mut files = ModelFiles::in_dir(&dir);
    files.model = dir.join("hand/duethoi_right.safetensors");
    let err = Model::load(&b, &files).err().expect("a rig is not a model").to_string();
    assert!(err.contains("duethoi_right.safetensors"), "{err}");
    let mut files = ModelFiles::in_dir(&dir);
    files.model =
        Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/models/dual.weights.safetensors"))
            .to_path_buf();
    let err = Model::load(&b, &files).err().expect("a single module is not the whole model").to_string();
    assert!(err.contains("dual.weights.safetensors"), "{err}");
}

// The suite again under DUETHOI_CPU_SIMD=avx2 and =baseline (tests/common: on_every_cpu_simd_level).
crate::on_every_cpu_simd_level!();
