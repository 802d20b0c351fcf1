//! all-MiniLM-L6-v2: a 6-layer BERT (hidden 384, 12 heads, WordPiece vocabulary of 30522), mean
//! pooled over the attention mask and L2-normalised, as sentence-transformers defines it.
//!
//! The token, position and type embeddings stay on the host (a table lookup per request); the
//! transformer runs on the backend; the pooled embedding is read back once per request (text is
//! encoded before sampling starts, so this read-back is outside any loop).

use std::path::Path;

use serde::Deserialize;

use super::TextEncoder;
use crate::backend::{Activation, AttentionAxis, Backend};
use crate::error::{Error, Result};
use crate::nn::{LayerNorm, Linear, ParamSource};
use crate::tensor::HostTensor;
use crate::weights::{RowTable, WeightFile, WeightLoader, TEXT_WEIGHTS_FILE, TOKENIZER_FILE};

/// The encoder's config, stored as JSON in its weight file (`duethoi.text/1`).
#[derive(Clone, Debug, Deserialize)]
pub struct MiniLmConfig {
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub max_position_embeddings: usize,
    pub type_vocab_size: usize,
    pub vocab_size: usize,
    pub layer_norm_eps: f32,
    /// Longest token sequence accepted, special tokens included.
    pub max_seq_length: usize,
}

struct BertLayer<B: Backend> {
    query: Linear<B>,
    key: Linear<B>,
    value: Linear<B>,
    attention_output: Linear<B>,
    attention_norm: LayerNorm<B>,
    intermediate: Linear<B>,
    output: Linear<B>,
    output_norm: LayerNorm<B>,
}

/// all-MiniLM-L6-v2 with its WordPiece tokenizer, weights on backend `B`.
pub struct MiniLm<B: Backend> {
    config: MiniLmConfig,
    tokenizer: tokenizers::Tokenizer,
    /// Kept as the file stores it (f16 in the shipped file); a request widens its tokens' rows.
    word_embeddings: RowTable,
    position_embeddings: HostTensor,
    token_type_embeddings: HostTensor,
    embedding_norm: LayerNorm<B>,
    layers: Vec<BertLayer<B>>,
}

impl<B: Backend> MiniLm<B> {
    /// Loads the weight file (`minilm-l6-v2.safetensors`) and the tokenizer (`tokenizer.json`)
    /// from `dir`, e.g. the shipped `weights/text/`.
    pub fn load_dir(backend: &B, dir: &Path) -> Result<Self> {
        Self::load(backend, &dir.join(TEXT_WEIGHTS_FILE), &dir.join(TOKENIZER_FILE))
    }

    /// Loads the encoder from a weight file and a `tokenizer.json`.
    pub fn load(backend: &B, weights: &Path, tokenizer: &Path) -> Result<Self> {
        // The two files are read and parsed side by side (the tokenizer's JSON takes about as
        // long as reading the 45 MB of weights).
        let (file, tok) =
            rayon::join(|| WeightFile::open(weights), || tokenizers::Tokenizer::from_file(tokenizer));
        Self::build(backend, &file?, tok, tokenizer)
    }

    /// The encoder from its weight file and the bytes of its `tokenizer.json`, both held in
    /// memory (a browser page's fetches); `tokenizer_name` stands for the tokenizer's path in
    /// errors.
    pub fn from_memory(
        backend: &B,
        weights: &WeightFile,
        tokenizer: &[u8],
        tokenizer_name: &Path,
    ) -> Result<Self> {
        Self::build(backend, weights, tokenizers::Tokenizer::from_bytes(tokenizer), tokenizer_name)
    }

    fn build(
        backend: &B,
        file: &WeightFile,
        tok: tokenizers::Result<tokenizers::Tokenizer>,
        tokenizer: &Path,
    ) -> Result<Self> {
        let weights = file.path();
        let config: MiniLmConfig = file.config_as()?;
        if config.num_attention_heads == 0 || config.hidden_size % config.num_attention_heads != 0 {
            return Err(Error::Config {
                path: weights.to_path_buf(),
                message: format!(
                    "{} heads do not divide hidden size {}",
                    config.num_attention_heads, config.hidden_size
                ),
            });
        }
        let mut tok = tok.map_err(|e| Error::Config {
            path: tokenizer.to_path_buf(),
            message: format!("not a usable tokenizer: {e}"),
        })?;
        // Sequences are padded per batch and over-long text is refused (see `token_ids`), so
        // the file's own truncation and fixed padding are switched off.
        tok.with_padding(None);
        tok.with_truncation(None)
            .map_err(|e| Error::Config { path: tokenizer.to_path_buf(), message: e.to_string() })?;

        let mut loader = WeightLoader::new(file);
        let (d, f) = (config.hidden_size, config.intermediate_size);
        let src: &mut dyn ParamSource = &mut loader;
        let word_embeddings = src.table("embeddings.word_embeddings.weight", [config.vocab_size, d])?;
        let position_embeddings =
            src.param("embeddings.position_embeddings.weight", &[config.max_position_embeddings, d])?;
        let token_type_embeddings =
            src.param("embeddings.token_type_embeddings.weight", &[config.type_vocab_size, d])?;
        let eps = config.layer_norm_eps;
        let embedding_norm = LayerNorm::load(backend, src, "embeddings.LayerNorm", d, eps)?;
        let mut layers = Vec::with_capacity(config.num_hidden_layers);
        for i in 0..config.num_hidden_layers {
            let p = format!("encoder.layer.{i}");
            layers.push(BertLayer {
                query: Linear::load(backend, src, &format!("{p}.attention.self.query"), d, d, true)?,
                key: Linear::load(backend, src, &format!("{p}.attention.self.key"), d, d, true)?,
                value: Linear::load(backend, src, &format!("{p}.attention.self.value"), d, d, true)?,
                attention_output: Linear::load(
                    backend,
                    src,
                    &format!("{p}.attention.output.dense"),
                    d,
                    d,
                    true,
                )?,
                attention_norm: LayerNorm::load(
                    backend,
                    src,
                    &format!("{p}.attention.output.LayerNorm"),
                    d,
                    eps,
                )?,
                intermediate: Linear::load(backend, src, &format!("{p}.intermediate.dense"), d, f, true)?,
                output: Linear::load(backend, src, &format!("{p}.output.dense"), f, d, true)?,
                output_norm: LayerNorm::load(backend, src, &format!("{p}.output.LayerNorm"), d, eps)?,
            });
        }
        // The sentence-transformers file also carries a pooler, which mean pooling does not use.
        loader.take_optional("pooler.dense.weight", &[d, d]);
        loader.take_optional("pooler.dense.bias", &[d]);
        loader.finish()?;
        Ok(Self {
            config,
            tokenizer: tok,
            word_embeddings,
            position_embeddings,
            token_type_embeddings,
            embedding_norm,
            layers,
        })
    }

    /// The config read from the weight file.
    pub fn config(&self) -> &MiniLmConfig {
        &self.config
    }

    /// Token, position and type-0 embeddings of padded id rows: `[batch, 1, len, hidden]`.
    fn embed_tokens(&self, ids: &[Vec<u32>], len: usize) -> Result<HostTensor> {
        let d = self.config.hidden_size;
        let mut out = vec![0.0f32; ids.len() * len * d];
        let mut word = vec![0.0f32; d];
        for (b, row) in ids.iter().enumerate() {
            for (t, &id) in row.iter().enumerate() {
                let o = &mut out[(b * len + t) * d..(b * len + t + 1) * d];
                self.word_embeddings.row_into(id as usize, &mut word);
                let pos = &self.position_embeddings.data()[t * d..(t + 1) * d];
                let typ = &self.token_type_embeddings.data()[..d];
                for j in 0..d {
                    o[j] = word[j] + pos[j] + typ[j];
                }
            }
        }
        HostTensor::new(&[ids.len(), 1, len, d], out)
    }
}

impl<B: Backend> TextEncoder<B> for MiniLm<B> {
    fn dim(&self) -> usize {
        self.config.hidden_size
    }

    fn token_ids(&self, text: &str) -> Result<Vec<u32>> {
        if text.trim().is_empty() {
            return Err(Error::invalid("text", "the instruction is empty"));
        }
        // Tokenising costs time and memory in the text's length, so a huge text stops first.
        crate::limits::check("text (bytes)", text.len(), crate::limits::MAX_TEXT_BYTES, "MAX_TEXT_BYTES")?;
        let enc = self
            .tokenizer
            .encode(text, true)
            .map_err(|e| Error::invalid("text", format!("could not tokenise the instruction: {e}")))?;
        let ids = enc.get_ids().to_vec();
        let max = self.config.max_seq_length.min(self.config.max_position_embeddings);
        if ids.len() > max {
            return Err(Error::invalid(
                "text",
                format!("the instruction is {} tokens long; the text encoder reads at most {max}", ids.len()),
            ));
        }
        if let Some(&bad) = ids.iter().find(|&&id| id as usize >= self.config.vocab_size) {
            return Err(Error::invalid("text", format!("token id {bad} is outside the vocabulary")));
        }
        Ok(ids)
    }

    fn embed_on_backend(&self, b: &B, texts: &[&str]) -> Result<B::Tensor> {
        let d = self.config.hidden_size;
        if texts.is_empty() {
            return b.upload(&HostTensor::new(&[0, d], Vec::new())?);
        }
        let ids: Vec<Vec<u32>> = texts.iter().map(|t| self.token_ids(t)).collect::<Result<_>>()?;
        let len = ids.iter().map(Vec::len).max().unwrap_or(0);
        let mut mask = vec![0.0f32; texts.len() * len];
        for (i, row) in ids.iter().enumerate() {
            mask[i * len..i * len + row.len()].fill(1.0);
        }
        let mask = b.upload(&HostTensor::new(&[texts.len(), 1, len], mask)?)?;
        let mut x = self.embedding_norm.forward(b, &b.upload(&self.embed_tokens(&ids, len)?)?)?;
        let heads = self.config.num_attention_heads;
        for l in &self.layers {
            let q = l.query.forward(b, &x, Activation::None)?;
            let k = l.key.forward(b, &x, Activation::None)?;
            let v = l.value.forward(b, &x, Activation::None)?;
            let a = b.attention(&q, &k, &v, heads, AttentionAxis::Slot, Some(&mask))?;
            let a = l.attention_output.forward(b, &a, Activation::None)?;
            x = l.attention_norm.forward(b, &b.add(&x, &a)?)?;
            let h = l.intermediate.forward(b, &x, Activation::Gelu)?;
            let h = l.output.forward(b, &h, Activation::None)?;
            x = l.output_norm.forward(b, &b.add(&x, &h)?)?;
        }
        // Mean over the real tokens, then unit length (sentence-transformers' Pooling and
        // Normalize modules; the norm is clamped at 1e-12 like torch's F.normalize).
        let hidden = b.reshape(&x, &[texts.len(), len, d])?;
        let pooled = b.masked_mean(&hidden, &b.reshape(&mask, &[texts.len(), len])?)?;
        b.l2_normalize(&pooled, 1e-12)
    }
}
