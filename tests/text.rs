//! The shipped text encoder (weights/text/) against an independent float64 PyTorch forward of the
//! same file (tests/fixtures/text_embeddings.json, written by tools/reference_text_embeddings.py),
//! on both backends, plus its behaviour on batches and bad text.

mod common;

use std::path::Path;

use duethoi::text::{MiniLm, TextEncoder};
use duethoi::{Backend, CpuBackend, Error};

fn text_dir() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/weights/text"))
}

fn fixture() -> serde_json::Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/text_embeddings.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn cosine(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>()
}

fn check_against_reference<B: Backend>(b: &B, tol: f32) {
    let enc = MiniLm::load_dir(b, text_dir()).unwrap();
    let fx = fixture();
    let cases = fx["cases"].as_array().unwrap();
    let texts: Vec<&str> = cases.iter().map(|c| c["text"].as_str().unwrap()).collect();
    // One batch of different lengths: padding must not change any row.
    let batch = enc.embed(b, &texts).unwrap();
    for (i, c) in cases.iter().enumerate() {
        let ids: Vec<u32> = c["ids"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u32).collect();
        assert_eq!(enc.token_ids(texts[i]).unwrap(), ids, "token ids of {:?}", texts[i]);
        let want: Vec<f32> =
            c["embedding"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
        let got = &batch.data()[i * 384..(i + 1) * 384];
        let worst = got.iter().zip(&want).map(|(g, w)| (g - w).abs()).fold(0.0f32, f32::max);
        assert!(worst < tol, "{} on {}: max deviation {worst} from the reference", texts[i], b.name());
        let alone = enc.embed(b, &[texts[i]]).unwrap();
        let worst_alone = alone.data().iter().zip(got).map(|(a, g)| (a - g).abs()).fold(0.0f32, f32::max);
        assert!(worst_alone < 1e-5, "batching changed {:?} by {worst_alone}", texts[i]);
    }
}

#[test]
fn cpu_embeddings_match_the_reference() {
    // f32 engine vs float64 reference over 6 layers: ~1e-6 per element; 2e-5 leaves margin
    // (embedding elements are ~0.05 in size).
    check_against_reference(&CpuBackend::new(), 2e-5);
}

#[test]
fn gpu_embeddings_match_the_reference() {
    let Some(g) = common::gpu() else { return };
    check_against_reference(g, 3e-5);
}

#[test]
fn paraphrases_score_higher_than_unrelated_sentences() {
    let c = CpuBackend::new();
    let enc = MiniLm::load_dir(&c, text_dir()).unwrap();
    let e = enc
        .embed(
            &c,
            &[
                "open the laptop with both hands",
                "use both hands to open the laptop",
                "lift the mug with the right hand",
                "the weather is sunny today",
            ],
        )
        .unwrap();
    let row = |i: usize| &e.data()[i * 384..(i + 1) * 384];
    let norm = cosine(row(0), row(0));
    assert!((norm - 1.0).abs() < 1e-5, "embeddings are unit length, got {norm}");
    let para = cosine(row(0), row(1));
    for other in [2, 3] {
        assert!(para > cosine(row(0), row(other)) + 0.1, "paraphrase {para} vs sentence {other}");
    }
}

#[test]
fn bad_text_gives_clear_errors() {
    let c = CpuBackend::new();
    let enc = MiniLm::load_dir(&c, text_dir()).unwrap();
    for empty in ["", "   \n\t"] {
        match enc.embed(&c, &[empty]) {
            Err(Error::InvalidArgument { message, .. }) => assert!(message.contains("empty"), "{message}"),
            other => panic!("empty text must be refused, got {other:?}"),
        }
    }
    let long = "open the box ".repeat(800);
    match enc.embed(&c, &["fine", &long]) {
        Err(Error::InvalidArgument { message, .. }) => assert!(message.contains("at most 256"), "{message}"),
        other => panic!("10 000-character text must be refused, got {other:?}"),
    }
    assert_eq!(enc.embed(&c, &[]).unwrap().shape(), &[0, 384]);
    assert!(matches!(MiniLm::load_dir(&c, Path::new("/nonexistent")), Err(Error::Io { .. })));
}

// The suite again under DUETHOI_CPU_SIMD=avx2 and =baseline (tests/common: on_every_cpu_simd_level).
crate::on_every_cpu_simd_level!();
