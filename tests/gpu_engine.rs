//! The GPU backend as an engine: an adapter must exist in CI, pipelines compile once per variant,
//! a host's own device can be shared, the backend is safe to use from several threads, and bad
//! calls give errors.

mod common;

use common::{assert_close, gpu, gpu_f16, rand_tensor};
use duethoi::{Activation, AttentionAxis, Backend, CpuBackend, Error, GpuBackend, HostTensor};

#[test]
fn gpu_adapter_is_found_in_ci() {
    match GpuBackend::headless() {
        Ok(g) => eprintln!("GPU adapter: {}", g.name()),
        Err(e) if std::env::var_os("CI").is_some() => panic!("CI has no GPU adapter: {e}"),
        Err(e) => eprintln!("\n*** NO GPU ADAPTER ({e}); GPU tests skip outside CI ***\n"),
    }
}

#[test]
fn software_adapters_are_reported_as_such() {
    let Some(g) = gpu() else { return };
    // Mesa's software Vulkan driver is the one CI runs on; hardware adapters are not software.
    let lavapipe = g.name().contains("llvmpipe");
    assert_eq!(g.is_software(), lavapipe, "{}", g.name());
}

#[test]
fn pipelines_are_compiled_once_per_variant() {
    let Some(_) = gpu() else { return };
    // A backend of its own, so other tests' pipelines do not count.
    let g = GpuBackend::headless().unwrap();
    let x = g.upload(&rand_tensor(&[9, 16], 1, 1.0)).unwrap();
    let w = g.upload(&rand_tensor(&[4, 16], 2, 1.0)).unwrap();
    for _ in 0..5 {
        g.linear(&x, &w, None, Activation::None).unwrap();
        g.gelu(&x).unwrap();
    }
    assert_eq!(g.cached_pipelines(), 2);
    g.linear(&x, &w, None, Activation::Silu).unwrap();
    assert_eq!(g.cached_pipelines(), 3);
    g.sync().unwrap();
}

#[test]
fn a_host_device_can_be_shared() {
    let Some(_) = gpu() else { return };
    // What an embedding application does: its own instance, adapter and device, with the
    // engine's published requirements.
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter =
        pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default())).unwrap();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_features: GpuBackend::required_features(),
        required_limits: GpuBackend::required_limits(),
        ..Default::default()
    }))
    .unwrap();
    let g = GpuBackend::from_wgpu(device.clone(), queue.clone()).unwrap();
    let x = rand_tensor(&[5, 8], 3, 1.0);
    let y = g.to_host(&g.softmax(&g.upload(&x).unwrap()).unwrap()).unwrap();
    let c = CpuBackend::new();
    let want = c.to_host(&c.softmax(&c.upload(&x).unwrap()).unwrap()).unwrap();
    assert_close("softmax on a host device", &y, &want, 1e-6, 1e-5);

    // A device below the engine's limits is refused with the reason.
    let (small, small_queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_limits: wgpu::Limits {
            max_compute_workgroup_storage_size: 4096,
            ..wgpu::Limits::downlevel_defaults()
        },
        ..Default::default()
    }))
    .unwrap();
    match GpuBackend::from_wgpu(small, small_queue) {
        Err(Error::GpuRequirements(msg)) => {
            assert!(msg.contains("max_compute_workgroup_storage_size"), "{msg}")
        }
        other => panic!("expected a requirements error, got {other:?}"),
    }
}

#[test]
fn many_threads_share_one_backend() {
    // Uploads, ops, drops (buffers back to the pool) and read-backs interleave across threads;
    // every thread must still see its own results.
    let Some(g) = gpu() else { return };
    let c = CpuBackend::new();
    std::thread::scope(|s| {
        for t in 0..4u64 {
            let c = &c;
            s.spawn(move || {
                for i in 0..20u64 {
                    let x = rand_tensor(&[3, 5, 2, 8], t * 100 + i, 1.0);
                    let w = rand_tensor(&[8, 8], t * 100 + i + 50, 0.4);
                    let run = |b: &dyn Fn(&HostTensor, &HostTensor) -> HostTensor| b(&x, &w);
                    let on_gpu = run(&|x, w| {
                        let (x, w) = (g.upload(x).unwrap(), g.upload(w).unwrap());
                        let h = g.linear(&x, &w, None, Activation::Gelu).unwrap();
                        drop(x);
                        let a = g.attention(&h, &h, &h, 2, AttentionAxis::Temporal, None).unwrap();
                        g.to_host(&g.layer_norm(&a, None, None, 1e-5).unwrap()).unwrap()
                    });
                    let on_cpu = run(&|x, w| {
                        let (x, w) = (c.upload(x).unwrap(), c.upload(w).unwrap());
                        let h = c.linear(&x, &w, None, Activation::Gelu).unwrap();
                        let a = c.attention(&h, &h, &h, 2, AttentionAxis::Temporal, None).unwrap();
                        c.to_host(&c.layer_norm(&a, None, None, 1e-5).unwrap()).unwrap()
                    });
                    assert_close(&format!("thread {t} iteration {i}"), &on_gpu, &on_cpu, 1e-4, 1e-4);
                }
            });
        }
    });
}

#[test]
fn gpu_ops_reject_bad_shapes_and_limits_with_errors() {
    let Some(g) = gpu() else { return };
    let t = |s: &[usize]| g.upload(&HostTensor::zeros(s)).unwrap();
    assert!(matches!(g.linear(&t(&[3, 4]), &t(&[5, 3]), None, Activation::None), Err(Error::Shape { .. })));
    assert!(matches!(g.modulate(&t(&[2, 3, 4]), &t(&[3, 4]), &t(&[3, 4])), Err(Error::Shape { .. })));
    let big = t(&[1, 2, 3, 258]);
    match g.attention(&big, &big, &big, 1, AttentionAxis::Slot, None) {
        Err(Error::InvalidArgument { message, .. }) => assert!(message.contains("128"), "{message}"),
        other => panic!("head dim 258 must be refused, got {other:?}"),
    }
    // Zero-sized tensors pass through every op without a dispatch.
    let empty = t(&[0, 16]);
    let w = t(&[4, 16]);
    assert_eq!(g.to_host(&g.linear(&empty, &w, None, Activation::None).unwrap()).unwrap().shape(), &[0, 4]);
    assert_eq!(g.to_host(&g.softmax(&empty).unwrap()).unwrap().numel(), 0);
    assert_eq!(g.to_host(&g.gelu(&t(&[0])).unwrap()).unwrap().numel(), 0);
}

#[test]
fn kernel_times_name_every_dispatch_and_leave_the_results_alone() {
    let Some(_) = gpu() else { return };
    // A backend of its own: timing is per device, and other tests record on the shared one.
    let g = GpuBackend::headless().unwrap();
    if !g.can_time_kernels() {
        assert!(matches!(g.time_kernels(|| Ok(())), Err(Error::GpuRequirements(_))));
        eprintln!("*** {} has no timestamp queries; kernel timing untested ***", g.name());
        return;
    }
    let x = g.upload(&rand_tensor(&[300, 128], 1, 1.0)).unwrap();
    let w = g.upload(&rand_tensor(&[384, 128], 2, 0.1)).unwrap();
    let plain = g.to_host(&g.linear(&x, &w, None, Activation::Gelu).unwrap()).unwrap();
    let started = std::time::Instant::now();
    let (timed, times) = g
        .time_kernels(|| {
            let y = g.linear(&x, &w, None, Activation::Gelu)?;
            for _ in 0..2 {
                g.gelu(&x)?;
            }
            g.to_host(&y)
        })
        .unwrap();
    let wall = started.elapsed().as_secs_f64();
    assert_eq!(timed.data(), plain.data(), "timing changed the result");
    let counts: Vec<(&str, usize)> = times.kernels.iter().map(|k| (k.entry, k.dispatches)).collect();
    assert_eq!(counts.len(), 2, "{counts:?}");
    assert!(counts.contains(&("linear", 1)) && counts.contains(&("unary", 2)), "{counts:?}");
    for k in &times.kernels {
        assert!(k.seconds > 0.0 && k.seconds < wall, "{}: {} s of a {wall} s call", k.entry, k.seconds);
    }
    assert!(times.kernels.windows(2).all(|w| w[0].seconds >= w[1].seconds), "slowest first");
    // Nested timing is refused; afterwards the device records untimed again, and times anew.
    let nested = g.time_kernels(|| g.time_kernels(|| Ok(())).map(|_| ()));
    assert!(matches!(nested, Err(Error::Gpu(_))), "{nested:?}");
    g.gelu(&x).unwrap();
    g.sync().unwrap();
    let (_, again) = g.time_kernels(|| g.gelu(&x).map(|_| ())).unwrap();
    assert_eq!(again.dispatches(), 1);
}

#[test]
fn split_pieces_are_read_in_place_and_copied_once_for_a_kernel_that_needs_them_dense() {
    let Some(_) = gpu() else { return };
    // A backend of its own: timing is per device, and other tests record on the shared one.
    let g = GpuBackend::headless().unwrap();
    if !g.can_time_kernels() {
        eprintln!("*** {} has no timestamp queries; view dispatches untested ***", g.name());
        return;
    }
    let qkv = rand_tensor(&[2, 9, 5, 3 * 16], 1, 1.0);
    let x = g.upload(&qkv).unwrap();
    let w = g.upload(&rand_tensor(&[8, 16], 2, 0.3)).unwrap();
    let c = CpuBackend::new();
    let cx = c.upload(&qkv).unwrap();
    let cw = c.upload(&g.to_host(&w).unwrap()).unwrap();
    let (out, times) = g
        .time_kernels(|| {
            let p = g.split(&x, &[16, 16, 16])?;
            assert!(p.iter().all(|t| t.is_view()));
            let a = g.attention(&p[0], &p[1], &p[2], 2, AttentionAxis::Temporal, None)?;
            let l = g.linear(&p[2], &w, None, Activation::None)?;
            // Two ops that need piece 1 dense share one copy.
            let s = g.silu(&p[1])?;
            let e = g.unary(duethoi::backend::UnaryOp::Exp, &p[1])?;
            Ok([g.to_host(&a)?, g.to_host(&l)?, g.to_host(&s)?, g.to_host(&e)?])
        })
        .unwrap();
    let counts: Vec<(&str, usize)> = times.kernels.iter().map(|k| (k.entry, k.dispatches)).collect();
    assert!(counts.contains(&("copy_columns", 1)), "one copy, for the ops that need it dense: {counts:?}");
    assert_eq!(times.dispatches(), 5, "{counts:?}");
    let p = c.split(&cx, &[16, 16, 16]).unwrap();
    let want = [
        c.attention(&p[0], &p[1], &p[2], 2, AttentionAxis::Temporal, None).unwrap(),
        c.linear(&p[2], &cw, None, Activation::None).unwrap(),
        c.silu(&p[1]).unwrap(),
        c.unary(duethoi::backend::UnaryOp::Exp, &p[1]).unwrap(),
    ];
    for (got, want) in out.iter().zip(&want) {
        let want = c.to_host(want).unwrap();
        for (a, b) in got.data().iter().zip(want.data()) {
            assert!((a - b).abs() <= 2e-5 + 1e-5 * b.abs(), "{a} vs {b}");
        }
    }
    // A host reading a buffer in place gets a dense tensor, and a read-back of a view its values.
    let piece = g.split(&x, &[16, 32]).unwrap().pop().unwrap();
    let dense = g.contiguous(&piece).unwrap();
    assert!(!dense.is_view() && dense.row_layout().offset == 0 && dense.row_layout().stride == 32);
    assert_eq!(piece.row_layout().offset, 16);
    assert_eq!(piece.row_layout().stride, 48);
    assert_eq!(g.to_host(&dense).unwrap(), g.to_host(&piece).unwrap());
}

#[test]
fn tensors_read_back_together_are_those_read_one_by_one_in_one_read_back() {
    if gpu().is_none() {
        return;
    }
    // A backend of its own, so that no other test's read-backs are counted.
    let g = GpuBackend::headless().unwrap();
    let a = rand_tensor(&[3, 5], 1, 1.0);
    let b = rand_tensor(&[7], 2, 1.0);
    let empty = HostTensor::new(&[0, 4], Vec::new()).unwrap();
    let (ga, gb, ge) = (g.upload(&a).unwrap(), g.upload(&b).unwrap(), g.upload(&empty).unwrap());
    // Work recorded behind the uploads is read after it ran.
    let gc = g.unary(duethoi::backend::UnaryOp::Exp, &ga).unwrap();
    let before = g.read_backs();
    let all = duethoi::backend::block_on(g.to_host_all_async(&[&gb, &ge, &gc, &ga])).unwrap();
    assert_eq!(g.read_backs() - before, 1);
    let one = |t: &duethoi::GpuTensor| g.to_host(t).unwrap();
    assert_eq!(all, vec![one(&gb), one(&ge), one(&gc), one(&ga)]);
    assert_eq!(all[3], a);
    assert_eq!(all[1].shape(), &[0, 4]);
    assert!(duethoi::backend::block_on(g.to_host_all_async(&[])).unwrap().is_empty());
    // The CPU backend reads them as its to_host does.
    let c = CpuBackend::new();
    let (ca, cb) = (c.upload(&a).unwrap(), c.upload(&b).unwrap());
    assert_eq!(duethoi::backend::block_on(c.to_host_all_async(&[&cb, &ca])).unwrap(), vec![b, a]);
}

#[test]
fn f16_weights_give_the_products_of_the_rounded_weights_in_f32() {
    let Some(g) = gpu_f16() else { return };
    let cpu = CpuBackend::new();
    // An odd element count (the last 32-bit word half padding) and edges past the 64×64 tiles.
    let (x, w, bias) =
        (rand_tensor(&[70, 37], 1, 1.0), rand_tensor(&[67, 37], 2, 0.5), rand_tensor(&[67], 3, 0.1));
    let rounded =
        HostTensor::new(w.shape(), w.data().iter().map(|&v| half::f16::from_f32(v).to_f32()).collect())
            .unwrap();
    assert_ne!(rounded, w);
    let gw = g.upload_weight(&w).unwrap();
    assert!(gw.is_half());
    assert_eq!(g.to_host(&gw).unwrap(), rounded, "an f16 weight reads back as its rounded values");
    let (gx, gb) = (g.upload(&x).unwrap(), g.upload(&bias).unwrap());
    let got = g.to_host(&g.linear(&gx, &gw, Some(&gb), Activation::Gelu).unwrap()).unwrap();
    let (cx, cb) = (cpu.upload(&x).unwrap(), cpu.upload(&bias).unwrap());
    let of = |w: &HostTensor| {
        cpu.to_host(&cpu.linear(&cx, &cpu.upload(w).unwrap(), Some(&cb), Activation::Gelu).unwrap()).unwrap()
    };
    // Sums in f32: the rounded weights' products to f32 accuracy, the exact weights' to f16's.
    assert_close("f16-weight linear vs rounded weights", &got, &of(&rounded), 1e-5, 1e-5);
    assert_close("f16-weight linear vs f32 weights", &got, &of(&w), 5e-3, 5e-3);
    let worst = got.data().iter().zip(of(&w).data()).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst > 1e-6, "the f16 kernel gave the f32 weights' products: {worst}");
    // Read back together with f32 tensors, each keeps its type.
    let both = duethoi::backend::block_on(g.to_host_all_async(&[&gx, &gw, &gb])).unwrap();
    assert_eq!(both, vec![x.clone(), rounded.clone(), bias.clone()]);
    // A guarded backend's f16 weight is written within its buffer.
    let guarded = g.with_guards();
    let gw_guarded = guarded.upload_weight(&w).unwrap();
    guarded.linear(&guarded.upload(&x).unwrap(), &gw_guarded, None, Activation::None).unwrap();
    guarded.check_guard(&gw_guarded).unwrap();
    // Only the weight may be f16; a value f16 cannot hold is refused, not made infinite.
    assert!(matches!(g.linear(&gw, &gw, None, Activation::None), Err(Error::InvalidArgument { .. })));
    let huge = HostTensor::new(&[1, 2], vec![1.0, 7.0e4]).unwrap();
    assert!(matches!(g.upload_weight(&huge), Err(Error::InvalidArgument { .. })));
    // Without f16 the same upload is f32 and exact.
    let plain = g.without_f16();
    assert!(!plain.uses_f16());
    let pw = plain.upload_weight(&w).unwrap();
    assert!(!pw.is_half());
    assert_eq!(plain.to_host(&pw).unwrap(), w);
}
