//! The engine in a browser page (wasm32-unknown-unknown): the CPU path behind a small
//! JavaScript API made with wasm-bindgen (docs/browser.md). The viewer page fetches the four
//! weight files and hands their bytes to [`Engine::new`]; a request is one line of a batch jobs
//! file (docs/batch.md: a JSON object with `object`, `text`, `seed`, `steps`, …; built-in objects
//! only, since a page has no files), and the answer is the motion as `duethoi.motion/1` JSON and
//! as the `.glb` scene the CLI writes.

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

    /// The built-in objects a job may name.
    pub fn objects(&self) -> Vec<String> {
        crate::object::library::builtin_names().into_iter().map(String::from).collect()
    }

    /// Generates the motion of one job (a jobs-file line as JSON): its `duethoi.motion/1` JSON
    /// and its `.glb` scene (hands, object and animation, as `duethoi generate -o NAME.glb`
    /// writes it).
    pub fn generate(&self, job: &str) -> std::result::Result<Generated, JsError> {
        self.run(job).map_err(js_error)
    }
}

/// One generated motion, as JSON and as a scene.
#[wasm_bindgen]
pub struct Generated {
    json: String,
    glb: Vec<u8>,
}

#[wasm_bindgen]
impl Generated {
    /// The `duethoi.motion/1` JSON.
    #[wasm_bindgen(getter)]
    pub fn json(&self) -> String {
        self.json.clone()
    }

    /// The `.glb` scene.
    #[wasm_bindgen(getter)]
    pub fn glb(&self) -> Vec<u8> {
        self.glb.clone()
    }
}

impl Engine {
    fn run(&self, job: &str) -> Result<Generated> {
        let spec: JobSpec = serde_json::from_str(job)
            .map_err(|e| Error::invalid("job", format!("not a jobs-file line: {e}")))?;
        if spec.object_file.is_some() {
            return Err(Error::invalid("job", "a page has no files: name a built-in object (`object`)"));
        }
        let resolved = spec.resolve(Path::new(""), &mut ObjectCache::default(), "hands")?;
        let motion = self.model.generate(&self.cpu, std::slice::from_ref(&resolved.request))?.remove(0);
        let glb = MotionFormat::Glb.encode(&motion, &resolved.object, &self.model)?;
        Ok(Generated { json: motion.to_json(), glb })
    }
}

fn js_error(e: Error) -> JsError {
    JsError::new(&e.to_string())
}
