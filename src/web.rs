//! The engine in a browser page (wasm32-unknown-unknown): the CPU path behind a small
//! JavaScript API made with wasm-bindgen (docs/browser.md). The page fetches the three weight
//! files and hands their bytes to [`Engine::new`]; a request is one line of a batch jobs file
//! (docs/batch.md: a JSON object with `object`, `text`, `seed`, `steps`, …; built-in objects only,
//! since a page has no files), and the answer is the motion as `duethoi.motion/1` JSON or as the
//! `.glb` scene the CLI writes.

use std::path::Path;

use wasm_bindgen::prelude::*;

use crate::batch::{JobSpec, MotionFormat, ObjectCache};
use crate::error::{Error, Result};
use crate::pipeline::{Model, ModelBytes};
use crate::CpuBackend;

/// A loaded model on the CPU backend, ready to generate.
#[wasm_bindgen]
pub struct Engine {
    cpu: CpuBackend,
    model: Model<CpuBackend>,
}

#[wasm_bindgen]
impl Engine {
    /// Loads the model from the bytes of `weights/duethoi-small.safetensors`,
    /// `weights/text/minilm-l6-v2.safetensors`, `weights/text/tokenizer.json` and
    /// `weights/hand/duethoi_right.safetensors` ([`Model::from_memory`]).
    #[wasm_bindgen(constructor)]
    pub fn new(
        model: Vec<u8>,
        text_weights: Vec<u8>,
        tokenizer: Vec<u8>,
        hand_rig: Vec<u8>,
    ) -> std::result::Result<Engine, JsError> {
        let cpu = CpuBackend::new();
        let model = Model::from_memory(&cpu, ModelBytes { model, text_weights, tokenizer, hand_rig })
            .map_err(js_error)?;
        Ok(Engine { cpu, model })
    }

    /// The model's name (`duethoi-small`).
    #[wasm_bindgen(getter)]
    pub fn name(&self) -> String {
        self.model.config().name.clone()
    }

    /// Generates the motion of one job (a jobs-file line as JSON) and returns it as
    /// `duethoi.motion/1` JSON.
    pub fn generate(&self, job: &str) -> std::result::Result<String, JsError> {
        self.run(job, MotionFormat::Json)
            .map(|bytes| String::from_utf8(bytes).expect("JSON is UTF-8"))
            .map_err(js_error)
    }

    /// Generates the motion of one job and returns its `.glb` scene (hands, object and
    /// animation, as `duethoi generate -o NAME.glb` writes it).
    pub fn generate_glb(&self, job: &str) -> std::result::Result<Vec<u8>, JsError> {
        self.run(job, MotionFormat::Glb).map_err(js_error)
    }
}

impl Engine {
    fn run(&self, job: &str, format: MotionFormat) -> Result<Vec<u8>> {
        let spec: JobSpec = serde_json::from_str(job)
            .map_err(|e| Error::invalid("job", format!("not a jobs-file line: {e}")))?;
        if spec.object_file.is_some() {
            return Err(Error::invalid("job", "a page has no files: name a built-in object (`object`)"));
        }
        let resolved = spec.resolve(Path::new(""), &mut ObjectCache::default(), "hands")?;
        let motion = self.model.generate(&self.cpu, std::slice::from_ref(&resolved.request))?.remove(0);
        format.encode(&motion, &resolved.object, &self.model)
    }
}

fn js_error(e: Error) -> JsError {
    JsError::new(&e.to_string())
}
