//! Text encoders: a language instruction → a fixed-size embedding that conditions the models.
//! DESIGN.md §5 fixes all-MiniLM-L6-v2 ([`MiniLm`]); the [`TextEncoder`] interface lets another
//! encoder (e.g. CLIP's text tower) stand in later.

mod minilm;

pub use minilm::{MiniLm, MiniLmConfig};

use std::future::Future;
use std::pin::Pin;

use crate::backend::Backend;
use crate::error::Result;
use crate::tensor::HostTensor;

/// A frozen text encoder run on a backend.
pub trait TextEncoder<B: Backend> {
    /// Length of one embedding.
    fn dim(&self) -> usize;

    /// The token ids the encoder reads for `text`, special tokens included. Fails on empty text
    /// and on text longer than the encoder's maximum sequence length.
    fn token_ids(&self, text: &str) -> Result<Vec<u32>>;

    /// Embeddings of `texts`, `[texts.len(), dim]`, one row each (unit length for MiniLM).
    fn embed(&self, backend: &B, texts: &[&str]) -> Result<HostTensor> {
        crate::backend::block_on(self.embed_async(backend, texts))
    }

    /// [`TextEncoder::embed`] as a future (it reads the encoder's output back from the backend;
    /// [`crate::backend::Backend::to_host_async`]).
    fn embed_async<'a>(&'a self, backend: &'a B, texts: &'a [&'a str]) -> TextFuture<'a> {
        Box::pin(async move {
            let embedding = self.embed_on_backend(backend, texts)?;
            backend.to_host_async(&embedding).await
        })
    }

    /// [`TextEncoder::embed`] left on the backend, `[texts.len(), dim]`: the pipeline
    /// conditions the models on it without a read-back.
    fn embed_on_backend(&self, backend: &B, texts: &[&str]) -> Result<B::Tensor>;
}

/// The future of [`TextEncoder::embed_async`].
pub type TextFuture<'a> = Pin<Box<dyn Future<Output = Result<HostTensor>> + 'a>>;
