//! The engine in a browser page (wasm32-unknown-unknown), behind a small JavaScript API made
//! with wasm-bindgen (docs/browser.md): on WebGPU where the browser offers it
//! ([`Engine::webgpu`]), else on the CPU path (`new Engine`). The viewer page fetches the four
//! weight files and hands their bytes over; a request is one line of a batch jobs file
//! (docs/batch.md: a JSON object with `object`, `text`, `seed`, `steps`, …; built-in objects
//! only, since a page has no files), and the answer is the motion as `duethoi.motion/1` JSON and
//! as the `.glb` scene the CLI writes.

use std::path::Path;
use std::rc::Rc;

use wasm_bindgen::prelude::*;

use crate::batch::{JobSpec, MotionFormat, ObjectCache};
use crate::error::{Error, Result};
use crate::pipeline::{Model, ModelBackend, ModelBytes};
use crate::{CpuBackend, GpuBackend};

/// A loaded model, ready to generate.
#[wasm_bindgen]
pub struct Engine {
    loaded: Rc<Loaded>,
}

/// The model on the backend it was loaded on.
enum Loaded {
    Cpu(CpuBackend, Model<CpuBackend>),
    Gpu(GpuBackend, Model<GpuBackend>),
}

#[wasm_bindgen]
impl Engine {
    /// Loads the model on the CPU backend from the bytes of `weights/duethoi-small.safetensors`,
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
        Ok(Engine { loaded: Rc::new(Loaded::Cpu(cpu, model)) })
    }

    /// Loads the model on the browser's WebGPU device (the same four files as `new Engine`).
    /// Rejects when the browser has no WebGPU adapter or the adapter falls short of the
    /// engine's limits (WebGPU's defaults); the page then falls back to `new Engine`.
    pub async fn webgpu(
        model: Vec<u8>,
        text_weights: Vec<u8>,
        tokenizer: Vec<u8>,
        hand_rig: Vec<u8>,
    ) -> std::result::Result<Engine, JsError> {
        let gpu = GpuBackend::headless_async().await.map_err(js_error)?;
        let model = Model::from_memory(&gpu, ModelBytes { model, text_weights, tokenizer, hand_rig })
            .map_err(js_error)?;
        Ok(Engine { loaded: Rc::new(Loaded::Gpu(gpu, model)) })
    }

    /// The model's name (`duethoi-small`).
    #[wasm_bindgen(getter)]
    pub fn name(&self) -> String {
        match &*self.loaded {
            Loaded::Cpu(_, model) => model.config().name.clone(),
            Loaded::Gpu(_, model) => model.config().name.clone(),
        }
    }

    /// The backend it runs on, as `duethoi generate` names it (`cpu (1 threads, baseline)`,
    /// `gpu: … (BrowserWebGpu, …)`).
    #[wasm_bindgen(getter)]
    pub fn backend(&self) -> String {
        use crate::backend::Backend;
        match &*self.loaded {
            Loaded::Cpu(cpu, _) => cpu.name(),
            Loaded::Gpu(gpu, _) => gpu.name(),
        }
    }

    /// The built-in objects a job may name.
    pub fn objects(&self) -> Vec<String> {
        crate::object::library::builtin_names().into_iter().map(String::from).collect()
    }

    /// Generates the motion of one job (a jobs-file line as JSON): a promise of its
    /// `duethoi.motion/1` JSON and its `.glb` scene (hands, object and animation, as
    /// `duethoi generate -o NAME.glb` writes it). On WebGPU the page stays responsive while the
    /// device works; the read-backs resolve from the event loop.
    pub fn generate(&self, job: String) -> js_sys::Promise {
        let loaded = self.loaded.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let generated = match &*loaded {
                Loaded::Cpu(cpu, model) => run(cpu, model, &job).await,
                Loaded::Gpu(gpu, model) => run(gpu, model, &job).await,
            };
            generated.map(JsValue::from).map_err(|e| js_error(e).into())
        })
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

async fn run<B: ModelBackend>(b: &B, model: &Model<B>, job: &str) -> Result<Generated> {
    let spec: JobSpec =
        serde_json::from_str(job).map_err(|e| Error::invalid("job", format!("not a jobs-file line: {e}")))?;
    if spec.object_file.is_some() {
        return Err(Error::invalid("job", "a page has no files: name a built-in object (`object`)"));
    }
    let resolved = spec.resolve(Path::new(""), &mut ObjectCache::default(), "hands")?;
    let motion = model.generate_async(b, &resolved.request).await?;
    let glb = MotionFormat::Glb.encode(&motion, &resolved.object, model)?;
    Ok(Generated { json: motion.to_json(), glb })
}

fn js_error(e: Error) -> JsError {
    JsError::new(&e.to_string())
}
