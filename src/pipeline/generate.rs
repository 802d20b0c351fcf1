//! One request through the whole model (DuetHOI §3): text → contact map → articulation plan →
//! guided DualFormer sampling → ManiVAE decoding → hand forward → proximity cues → ProxiRefine
//! → placement. docs/pipeline.md describes each step and the spaces they work in.

use std::sync::Arc;

use glam::{Affine3A, Mat3, Vec3};

use super::model::{Model, ModelBackend};
use super::motion::{HandMotion, Motion, MotionObject, ObjectOrigin};
use super::request::{Hands, ObjectSource, Request};
use crate::diffusion::SamplingPlan;
use crate::error::{Error, Result};
use crate::geometry::proximity::ProxiCueParams;
use crate::hand::{HandPose, HandTrack, Side, NUM_OUTPUT_JOINTS, POSE_ROT6D_LEN};
use crate::models::{
    slot_widths, stack_rows, DualCondition, ProxiRefine, SlotPresence, HAND_CUE_WIDTH, INITIAL_NOISE_STREAM,
    OBJECT_DIM, SLOT_NAMES,
};
use crate::object::{ArticulatedObject, Joint, ObjectState, SurfaceSamples};
use crate::tensor::HostTensor;

pub use crate::object::SURFACE_POINTS_SEED;

/// The hands in ProxiRefine's role order (slot 0 left, 1 right) and the motion's.
const SIDES: [Side; 2] = [Side::Left, Side::Right];

/// Where a request is in the pipeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Text embedding, surface points, contact map and articulation plan.
    Conditioning,
    /// Reverse diffusion is about to start: `steps` steps (conditioning is done).
    Sampling { steps: usize },
    /// Reverse diffusion: `step` of `steps` recorded (from 1).
    Denoising { step: usize, steps: usize },
    /// ManiVAE decoding, hand forward, proximity cues, ProxiRefine and the contact fit.
    Refining,
    /// The motion is complete.
    Done,
}

/// A progress report: request `request` (from 0) of `requests` has reached `stage`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    pub request: usize,
    pub requests: usize,
    pub stage: Stage,
}

/// A request after validation, with its object resolved.
struct Prepared<'r> {
    request: &'r Request,
    object: Arc<ArticulatedObject>,
}

/// One request conditioned for sampling ([`Model::condition`]): what the sampling loop reads,
/// and what the stages after it need again.
struct Conditioned<B: ModelBackend> {
    surface: SurfaceSamples,
    /// ManiVAE's farthest-point picks of the surface points (indices, on the backend).
    picks: B::Tensor,
    conditional: DualCondition<B>,
    unconditional: Option<DualCondition<B>>,
    plan: SamplingPlan,
    x_t: B::Tensor,
    hands: Hands,
    guidance: f32,
    seed: u64,
}

/// What requests must share to be sampled as one batch: the plan, the guidance scale (its
/// bits) and the hands.
#[derive(Clone, Debug, PartialEq, Eq)]
struct BatchKey {
    timesteps: Vec<usize>,
    guidance: u32,
    hands: Hands,
}

impl<B: ModelBackend> Conditioned<B> {
    fn key(&self) -> BatchKey {
        BatchKey {
            timesteps: self.plan.timesteps.clone(),
            guidance: self.guidance.to_bits(),
            hands: self.hands,
        }
    }
}

/// Every present hand for all frames on the backend, hands in the order of `sides`: what
/// ManiVAE decoded, or ProxiRefine's residuals applied to it. Nothing of it is read back before
/// the motion is assembled ([`Model::assemble`]).
struct BackendHands<T> {
    sides: Vec<Side>,
    /// `[frames, hands, 3]` object-centred wrist positions `R = T − O^α` (world axes, metres).
    r: T,
    /// `[frames, hands, 96]` rot6d poses (world frame) as the model gave them: columns that
    /// Gram–Schmidt makes a rotation.
    pose: T,
    /// Whether `pose` holds its Gram–Schmidt decode's columns already.
    proper: bool,
    /// The model that gave them, for the error of a non-finite value.
    from: &'static str,
}

/// A request after everything that runs on the backend: its row of the sample and the
/// finished hands and joints, all on the backend, to be read back together.
struct Finishing<T> {
    /// `[N, width]`: the request's row of the destandardised sample (the object track is read
    /// from it on the host).
    sample: T,
    /// `[N, 10]`: the object track
    /// ([`crate::backend::ops::proximity::ProximityOps::object_states`]), not read back.
    track: T,
    hands: BackendHands<T>,
    /// `[frames, hands, 21, 3]`, where the request asks for joints.
    joints: Option<T>,
}

impl<T> Finishing<T> {
    /// What is read back: the sample row, the wrists, the poses and the joints (if any), in
    /// this order.
    fn wanted(&self) -> Vec<&T> {
        [&self.sample, &self.hands.r, &self.hands.pose].into_iter().chain(self.joints.as_ref()).collect()
    }
}

/// A motion kept on the backend ([`Model::generate_on_device`]): everything a renderer draws,
/// per frame, in the model's frame; draw it under [`DeviceMotion::placement`]. On a
/// [`crate::GpuBackend`] each tensor's `buffer()` is a wgpu storage buffer (`STORAGE |
/// COPY_SRC`) of row-major `f32`s from offset 0. Keep the tensors while the host uses the
/// buffers: a dropped tensor's buffer goes back to the engine's pool.
pub struct DeviceMotion<T> {
    /// The hands, in the order of the tensors' hand axis (left before right).
    pub sides: Vec<Side>,
    /// `[frames, 10]`: the object's state per frame `[α (3), β (6), γ]`, as
    /// [`ObjectState::to_array`] writes it (β the first two columns of `R_obj`).
    pub object_track: T,
    /// `[frames, V_obj, 3]`: the object's vertices posed per frame, metres, the base part's
    /// vertices first, then the moving part's ([`DeviceMotion::object_triangles`] indexes them).
    pub object_vertices_m: T,
    /// The object's triangles, counter-clockwise seen from outside, indices into a frame of
    /// [`DeviceMotion::object_vertices_m`].
    pub object_triangles: Vec<[u32; 3]>,
    /// `[frames, hands, 3]`: the wrists, metres.
    pub wrist_m: T,
    /// `[frames, hands, 16·6]`: the hands' rot6d poses (global orient first), each pair of
    /// columns orthonormal.
    pub pose_rot6d: T,
    /// `joints_m: [frames, hands, 21, 3]` and the skinned `vertices_m: [frames, hands, V, 3]`
    /// (the rig's faces index them, mirrored for a left hand), as [`Model::skinned_hands`] gives.
    pub hands: crate::hand::HandTensors<T>,
    /// The request's placement: the transform from the model's frame to the host's world.
    pub placement: Affine3A,
}

impl<B: ModelBackend> Model<B> {
    /// One request generated with nothing read back: the motion's tensors stay on `b`
    /// ([`DeviceMotion`]), every stage recorded and submitted (not waited for), so a host
    /// renderer sharing the device draws them without a round trip. The motion is
    /// [`Model::generate`]'s without the contact fit, which runs on the host on a read-back
    /// motion: a request asking for it (`contact_fit`, the default) is refused, naming the
    /// field. Values are not checked for NaN or Inf (that needs a read-back); weights that
    /// overflow f32 give non-finite vertices.
    pub fn generate_on_device(&self, b: &B, request: &Request) -> Result<DeviceMotion<B::Tensor>> {
        let p = self.prepare(0, request)?;
        if request.contact_fit {
            return Err(Error::InvalidRequest {
                index: 0,
                field: "contact_fit",
                message: "the contact fit runs on the host, on a motion read back; set it false to keep \
                          the motion on the device, or generate the motion with Model::generate"
                    .into(),
            });
        }
        let object = &*p.object;
        let c = crate::backend::block_on(self.condition(b, &p, &mut |_| {}))?;
        let sample = self.sample_together(b, &[&c], &mut |_, _| {})?;
        let x = b.reshape(&sample, &[self.config.frames, self.dual.width()])?;
        let Finishing { sample, track, hands, .. } = self.finish_on_backend(b, &p, &c, x, false)?;
        let (wrist_m, pose_rot6d, tensors) = self.world_hands(b, request, &track, &hands)?;
        let slot = b.split(&sample, &slot_widths(self.config.mani.latent))?.pop().expect("five slots");
        let (mut points, mut object_triangles) = (Vec::new(), Vec::new());
        for (id, part) in object.parts() {
            let mesh = part.mesh();
            let first = (points.len() / 4) as u32;
            points.extend(mesh.positions.iter().flat_map(|v| [v.x, v.y, v.z, id.index() as f32]));
            object_triangles.extend(mesh.faces.iter().map(|f| f.map(|v| first + v)));
        }
        let points = b.upload(&HostTensor::new(&[points.len() / 4, 4], points)?)?;
        let object_vertices_m = b.pose_points(object, &slot, &points, true)?;
        // A host reads these buffers in place: none may be a view.
        let motion = DeviceMotion {
            sides: hands.sides,
            object_track: b.contiguous(&track)?,
            object_vertices_m: b.contiguous(&object_vertices_m)?,
            object_triangles,
            wrist_m: b.contiguous(&wrist_m)?,
            pose_rot6d: b.contiguous(&pose_rot6d)?,
            hands: crate::hand::HandTensors {
                joints_m: b.contiguous(&tensors.joints_m)?,
                vertices_m: b.contiguous(&tensors.vertices_m)?,
            },
            placement: request.placement.transform(),
        };
        b.submit();
        Ok(motion)
    }

    /// Generates one motion per request, in order, on `b` (the backend the model was loaded on).
    /// Every request is checked first, so a bad one fails the call before any work (an
    /// [`Error::InvalidRequest`] naming it and its field).
    pub fn generate(&self, b: &B, requests: &[Request]) -> Result<Vec<Motion>> {
        self.generate_with_progress(b, requests, &mut |_| {})
    }

    /// [`Model::generate`], calling `on_progress` as each request moves through the stages.
    pub fn generate_with_progress(
        &self,
        b: &B,
        requests: &[Request],
        on_progress: &mut dyn FnMut(Progress),
    ) -> Result<Vec<Motion>> {
        let mut motions = Vec::with_capacity(requests.len());
        self.generate_each(b, requests, on_progress, &mut |_, motion| {
            motions.push(motion);
            Ok(())
        })?;
        Ok(motions)
    }

    /// [`Model::generate_with_progress`] that hands each motion to `on_motion(index, motion)` as
    /// soon as it is done instead of keeping them all, so a long batch can be written as it goes.
    /// Every request is checked before any work; an error from `on_motion` stops the run, and so
    /// does a signal once [`crate::interrupt::install_handler`] ran ([`Error::Interrupted`],
    /// checked before each request).
    pub fn generate_each(
        &self,
        b: &B,
        requests: &[Request],
        on_progress: &mut dyn FnMut(Progress),
        on_motion: &mut dyn FnMut(usize, Motion) -> Result<()>,
    ) -> Result<()> {
        self.generate_batched_each(b, requests, 1, on_progress, on_motion)
    }

    /// [`Model::generate`] with requests sampled together: those that share the sampler (and
    /// step count), the guidance scale and the hands run their reverse diffusion as one batch of
    /// up to `max_batch` rows, each row with its own conditions and seed, so one evaluation of the
    /// network per step serves them all. Conditioning and the stages after sampling still run
    /// per request, but a batch's samples and finished hands are read back together, once, and
    /// the contact fits run after that read-back. Batches are formed in request order (a request
    /// joins the first batch of its kind); the motions come back in request order. With
    /// `max_batch = 1` this is [`Model::generate`]. A row of a batch draws the same noise as its request alone, but
    /// the matrix products of a larger batch may round differently (about 1e-3 m on the CPU), so
    /// a motion's bytes depend on the batch it was sampled in.
    pub fn generate_batched(&self, b: &B, requests: &[Request], max_batch: usize) -> Result<Vec<Motion>> {
        let mut motions: Vec<Option<Motion>> = (0..requests.len()).map(|_| None).collect();
        self.generate_batched_each(b, requests, max_batch, &mut |_| {}, &mut |i, motion| {
            motions[i] = Some(motion);
            Ok(())
        })?;
        Ok(motions.into_iter().map(|m| m.expect("every request gives a motion")).collect())
    }

    /// [`Model::generate_batched`] that reports progress and hands each motion to
    /// `on_motion(index, motion)` as soon as it is done (a batch's motions one after the
    /// other, after its sampling), as [`Model::generate_each`] does. Every request is checked
    /// before any work; a signal stops the run before the next batch.
    pub fn generate_batched_each(
        &self,
        b: &B,
        requests: &[Request],
        max_batch: usize,
        on_progress: &mut dyn FnMut(Progress),
        on_motion: &mut dyn FnMut(usize, Motion) -> Result<()>,
    ) -> Result<()> {
        let prepared = requests
            .iter()
            .enumerate()
            .map(|(index, request)| self.prepare(index, request))
            .collect::<Result<Vec<_>>>()?;
        let count = requests.len();
        for batch in self.sampling_batches(requests, max_batch)? {
            crate::interrupt::check("generation")?;
            let mut conditioned = Vec::with_capacity(batch.len());
            for &i in &batch {
                let mut report = |stage| on_progress(Progress { request: i, requests: count, stage });
                conditioned.push(crate::backend::block_on(self.condition(b, &prepared[i], &mut report))?);
            }
            let rows: Vec<&Conditioned<B>> = conditioned.iter().collect();
            let sample = self.sample_together(b, &rows, &mut |step, steps| {
                for &i in &batch {
                    on_progress(Progress {
                        request: i,
                        requests: count,
                        stage: Stage::Denoising { step, steps },
                    });
                }
            })?;
            // Every row's hands through ManiVAE, the cues and ProxiRefine on the backend, then
            // all of them with the sample in one read-back.
            let (frames, width) = (self.config.frames, self.dual.width());
            let rows = b.split(
                &b.reshape(&sample, &[1, batch.len() * frames * width])?,
                &vec![frames * width; batch.len()],
            )?;
            let mut finishing = Vec::with_capacity(batch.len());
            for ((&i, c), row) in batch.iter().zip(&conditioned).zip(&rows) {
                on_progress(Progress { request: i, requests: count, stage: Stage::Refining });
                let x = b.reshape(row, &[frames, width])?;
                finishing.push(self.finish_on_backend(b, &prepared[i], c, x, true)?);
            }
            let wanted: Vec<&B::Tensor> = finishing.iter().flat_map(Finishing::wanted).collect();
            let mut read = crate::backend::block_on(b.to_host_all_async(&wanted))?.into_iter();
            for (&i, finishing) in batch.iter().zip(finishing) {
                let reads: Vec<HostTensor> = read.by_ref().take(finishing.wanted().len()).collect();
                let motion = self.complete(&prepared[i], finishing, reads)?;
                on_progress(Progress { request: i, requests: count, stage: Stage::Done });
                on_motion(i, motion)?;
            }
        }
        Ok(())
    }

    /// How [`Model::generate_batched`] samples `requests`: their indices in sampling batches of
    /// at most `max_batch`, each request joining the first open batch of its kind (sampler and
    /// steps, guidance, hands), in request order.
    pub fn sampling_batches(&self, requests: &[Request], max_batch: usize) -> Result<Vec<Vec<usize>>> {
        if max_batch == 0 {
            return Err(Error::invalid("generate", "a batch holds at least one request"));
        }
        let mut batches: Vec<(BatchKey, Vec<usize>)> = Vec::new();
        for (i, request) in requests.iter().enumerate() {
            let key = BatchKey {
                timesteps: SamplingPlan::new(&self.schedule, request.sampler)?.timesteps,
                guidance: request.guidance.to_bits(),
                hands: request.hands,
            };
            match batches.iter_mut().find(|(k, members)| *k == key && members.len() < max_batch) {
                Some((_, members)) => members.push(i),
                None => batches.push((key, vec![i])),
            }
        }
        Ok(batches.into_iter().map(|(_, members)| members).collect())
    }

    /// One request's motion as a future, for hosts that cannot block on the device (a browser
    /// page on WebGPU): the same work as [`Model::generate`], whose one read-back (the sample
    /// with the finished hands and their joints) is awaited instead of waited for
    /// ([`crate::backend::Backend::to_host_all_async`]).
    pub async fn generate_async(&self, b: &B, request: &Request) -> Result<Motion> {
        let prepared = self.prepare(0, request)?;
        self.generate_one(b, &prepared, &mut |_| {}).await
    }

    fn prepare<'r>(&self, index: usize, request: &'r Request) -> Result<Prepared<'r>> {
        let object = request.resolve(index, self.config.frames, self.schedule.len())?;
        self.text.token_ids(&request.text).map_err(|e| Error::InvalidRequest {
            index,
            field: "text",
            message: match e {
                Error::InvalidArgument { message, .. } => message,
                other => other.to_string(),
            },
        })?;
        Ok(Prepared { request, object })
    }

    async fn generate_one(&self, b: &B, p: &Prepared<'_>, report: &mut dyn FnMut(Stage)) -> Result<Motion> {
        let conditioned = self.condition(b, p, report).await?;
        let sample = self.sample_together(b, &[&conditioned], &mut |step, steps| {
            report(Stage::Denoising { step, steps })
        })?;
        report(Stage::Refining);
        let x = b.reshape(&sample, &[self.config.frames, self.dual.width()])?;
        let finishing = self.finish_on_backend(b, p, &conditioned, x, true)?;
        let reads = b.to_host_all_async(&finishing.wanted()).await?;
        self.complete(p, finishing, reads)
    }

    /// Everything before the sampling loop for one request: the text embedding, the surface
    /// points, the contact map, the articulation plan, DualFormer's conditions for both
    /// guidance branches, the slot presence and the initial noise.
    async fn condition(
        &self,
        b: &B,
        p: &Prepared<'_>,
        report: &mut dyn FnMut(Stage),
    ) -> Result<Conditioned<B>> {
        let (request, object) = (p.request, &*p.object);
        let (frames, m) = (self.config.frames, self.config.points);
        report(Stage::Conditioning);
        // Nothing of the conditioning is read back: the text embedding, the contact map and
        // the articulation plan stay on the backend for the models after them.
        let text = self.text.embed_on_backend(b, &[request.text.as_str()])?;
        let text_dim = self.text.dim();
        let surface = object.sample_surface(m, SURFACE_POINTS_SEED);
        let points = b.upload(&HostTensor::new(
            &[1, m, 3],
            surface.points.iter().flat_map(|p| p.to_array()).collect(),
        )?)?;

        let contact = match &self.contact {
            Some(contact) => contact.sample(b, &points, &text, request.seed)?,
            None => b.full(&[1, m], 0.0)?,
        };
        let contact = b.reshape(&contact, &[1, m, 1])?;
        let art_reference = self.art_reference(b, object, request, &points, &contact, &text)?;

        let dual = &self.dual;
        let object_feature = dual.object_feature(b, &points, &contact)?;
        let conditional = dual.condition(b, &text, &object_feature, &art_reference)?;
        let unconditional = if request.guidance != 1.0 {
            let zero_text = b.full(&[1, text_dim], 0.0)?;
            Some(dual.condition(b, &zero_text, &object_feature, &art_reference)?)
        } else {
            None
        };
        let picks = b.farthest_point_sample(&points, self.config.mani.points)?;
        let plan = SamplingPlan::new(&self.schedule, request.sampler)?;
        report(Stage::Sampling { steps: plan.len() });
        let x_t = b.randn(&[1, frames, dual.width()], request.seed, INITIAL_NOISE_STREAM)?;
        Ok(Conditioned {
            surface,
            picks,
            conditional,
            unconditional,
            plan,
            x_t,
            hands: request.hands,
            guidance: request.guidance,
            seed: request.seed,
        })
    }

    /// Reverse diffusion of `items` (requests of one [`BatchKey`]) as one batch, each row with
    /// its own conditions, presence and seed; the destandardised sample `[items, N, width]`.
    /// `on_step(step, steps)` after each step is recorded (from 1).
    fn sample_together(
        &self,
        b: &B,
        items: &[&Conditioned<B>],
        on_step: &mut dyn FnMut(usize, usize),
    ) -> Result<B::Tensor> {
        let first = items.first().ok_or_else(|| Error::invalid("generate", "an empty batch"))?;
        let key = first.key();
        if items.iter().any(|c| c.key() != key) {
            return Err(Error::invalid(
                "generate",
                "a batch's requests must share sampler, guidance and hands",
            ));
        }
        let dual = &self.dual;
        let conditional = DualCondition::stack(b, &items.iter().map(|c| &c.conditional).collect::<Vec<_>>())?;
        let unconditional = match first.unconditional {
            Some(_) => Some(DualCondition::stack(
                b,
                &items.iter().map(|c| c.unconditional.as_ref().expect("the same key")).collect::<Vec<_>>(),
            )?),
            None => None,
        };
        let frames = self.config.frames;
        let presence = match first.hands {
            Hands::Both => None,
            hands => {
                let one = slot_presence(hands, frames);
                let rows = one.data().repeat(items.len());
                let present = HostTensor::new(&[items.len(), frames, SLOT_NAMES.len()], rows)?;
                Some(SlotPresence::new(b, &present, self.config.mani.latent)?)
            }
        };
        let x_t = stack_rows(b, &items.iter().map(|c| &c.x_t).collect::<Vec<_>>())?;
        let seeds: Vec<u64> = items.iter().map(|c| c.seed).collect();
        let steps = first.plan.len();
        let sample = dual.sample(
            b,
            x_t,
            &first.plan,
            &conditional,
            unconditional.as_ref(),
            first.guidance,
            presence.as_ref(),
            &seeds,
            &mut |step| on_step(step + 1, steps),
        )?;
        dual.destandardise(b, &sample)
    }

    /// Everything after the sampling loop for one request, all on the backend, from its row
    /// `x: [N, width]` of the destandardised sample: the object track, ManiVAE decoding,
    /// ProxiRefine and the final joints (where the request asks for them and `joints` is set).
    /// [`Model::complete`] finishes it from the read-back of [`Finishing::wanted`].
    fn finish_on_backend(
        &self,
        b: &B,
        p: &Prepared<'_>,
        c: &Conditioned<B>,
        x: B::Tensor,
        joints: bool,
    ) -> Result<Finishing<B::Tensor>> {
        let (request, object) = (p.request, &*p.object);
        let slots: [B::Tensor; 5] = b
            .split(&x, &slot_widths(self.config.mani.latent))?
            .try_into()
            .map_err(|_| Error::invalid("generate", "the sample has five slots"))?;
        // `[N, 10]`: the object state of each frame, as the host reads it from the sample.
        let track = b.object_states(object, &slots[4])?;
        let sides: Vec<Side> = SIDES.into_iter().filter(|&s| request.hands.has(s)).collect();
        let decoded = self.decode_hands(b, object, &c.picks, &c.surface, &slots, &sides)?;
        let hands = match &self.refine {
            Some(refine) => self.refine_hands(b, refine, object, request, &slots[4], &track, decoded)?,
            None => decoded,
        };
        let joints = if joints && request.joints {
            Some(self.world_hands(b, request, &track, &hands)?.2.joints_m)
        } else {
            None
        };
        Ok(Finishing { sample: x, track, hands, joints })
    }

    /// A request's motion from its [`Finishing`] and the read-back of [`Finishing::wanted`]:
    /// the motion assembled and placed, then the contact fit (on the host).
    fn complete(
        &self,
        p: &Prepared<'_>,
        finishing: Finishing<B::Tensor>,
        reads: Vec<HostTensor>,
    ) -> Result<Motion> {
        let (request, object) = (p.request, &*p.object);
        let mut motion = self.assemble(object, request, finishing, reads)?;
        if request.contact_fit {
            super::fit::fit_contacts(&mut motion, object, &self.hands, &super::fit::FitParams::default())?;
        }
        Ok(motion)
    }

    /// ArtPlanner's reference `γ̄: [1, N]`: zeros for a rigid object, γ_1 everywhere without
    /// ArtPlanner (`no_art`), else the decoded prior mean (or a prior sample), on the backend.
    fn art_reference(
        &self,
        b: &B,
        object: &ArticulatedObject,
        request: &Request,
        points: &B::Tensor,
        contact: &B::Tensor,
        text: &B::Tensor,
    ) -> Result<B::Tensor> {
        let frames = self.config.frames;
        if matches!(object.joint(), Joint::Rigid) {
            return b.full(&[1, frames], 0.0);
        }
        match &self.art {
            None => b.full(&[1, frames], request.initial_articulation),
            Some(art) => {
                let cond = art.condition(b, points, contact, text, &[request.initial_articulation])?;
                let seed = request.stochastic_art.then_some(request.seed);
                art.plan(b, &cond, seed)
            }
        }
    }

    /// ManiVAE decodes each present hand's tokens per frame in the canonical right-hand space
    /// (left hands mirrored in, and their poses mirrored back out), seeing the object's FPS
    /// points (`picks`, indices into `surface`) rotated and articulated for the frame, relative
    /// to the wrist. `slots` are the sample's five slots `[N, w]` on the backend.
    fn decode_hands(
        &self,
        b: &B,
        object: &ArticulatedObject,
        picks: &B::Tensor,
        surface: &SurfaceSamples,
        slots: &[B::Tensor; 5],
        sides: &[Side],
    ) -> Result<BackendHands<B::Tensor>> {
        let k = self.config.mani.points;
        let frames = self.config.frames;
        let hands = sides.len();
        let s = frames * hands;
        let token = self.config.mani.latent;
        // x negated: a left hand's wrist and points in the canonical right-hand space.
        let mirror = b.upload(&HostTensor::new(&[1, 3], vec![-1.0, 1.0, 1.0])?)?;
        let canonical = |side: Side, x: &B::Tensor| -> Result<B::Tensor> {
            match side {
                Side::Left => b.mul(x, &mirror),
                Side::Right => Ok(x.clone()),
            }
        };
        // Per frame, hand after hand: each hand's `[N, w]` side by side, `[N, hands · w]`.
        let per_hand = |of: &dyn Fn(Side) -> Result<B::Tensor>| -> Result<B::Tensor> {
            let parts = sides.iter().map(|&side| of(side)).collect::<Result<Vec<_>>>()?;
            match parts.as_slice() {
                [one] => Ok(one.clone()),
                parts => b.concat(&parts.iter().collect::<Vec<_>>()),
            }
        };
        let (z_slot, r_slot) = (|side| side_slot(side), |side| 2 + side_slot(side));
        let z = b.reshape(&per_hand(&|side| Ok(slots[z_slot(side)].clone()))?, &[s, token])?;
        let r_t = b.reshape(&per_hand(&|side| canonical(side, &slots[r_slot(side)]))?, &[s, 3])?;
        let r_world = b.reshape(&per_hand(&|side| Ok(slots[r_slot(side)].clone()))?, &[frames, hands, 3])?;
        // The FPS points, rotated and articulated per frame but not translated (docs/models.md,
        // ManiVAE), on the backend; a left hand sees them mirrored.
        let table: Vec<f32> = surface
            .points
            .iter()
            .zip(&surface.part_ids)
            .flat_map(|(p, part)| [p.x, p.y, p.z, part.index() as f32])
            .collect();
        let table = b.upload(&HostTensor::new(&[1, surface.points.len(), 4], table)?)?;
        let picked = b.reshape(&b.gather_rows(&table, picks)?, &[k, 4])?;
        let posed = b.pose_points(object, &slots[4], &picked, false)?;
        let posed = per_hand(&|side| b.reshape(&canonical(side, &posed)?, &[frames, k * 3]))?;
        let g = self.mani.object_feature(b, &b.reshape(&posed, &[s, k, 3])?, &r_t)?;
        // The poses made proper rotations and the left hands' mirrored back out, on the
        // backend: M R M in rot6d (M = diag(−1, 1, 1)) negates c₀'s y, z and c₁'s x, which
        // commutes with Gram–Schmidt exactly.
        let decoded = self.mani.decode(b, &z, &r_t, &g)?;
        let pose = b.reshape(&b.orthonormalize_rot6d(&decoded)?, &[frames, hands, POSE_ROT6D_LEN])?;
        let pose = if sides.contains(&Side::Left) {
            let signs: Vec<f32> = sides
                .iter()
                .flat_map(|&side| {
                    let joint: [f32; 6] =
                        if side == Side::Left { [1.0, -1.0, -1.0, -1.0, 1.0, 1.0] } else { [1.0; 6] };
                    joint.repeat(POSE_ROT6D_LEN / 6)
                })
                .collect();
            b.mul(&pose, &b.upload(&HostTensor::new(&[1, hands, POSE_ROT6D_LEN], signs)?)?)?
        } else {
            pose
        };
        Ok(BackendHands { sides: sides.to_vec(), r: r_world, pose, proper: true, from: "ManiVAE's poses" })
    }

    /// The hand forward of `hands` with the object track `track: [frames, 10]`
    /// ([`crate::backend::ops::proximity::ProximityOps::object_states`]), on the backend: the
    /// wrists `[frames, hands, 3]` in the model's frame, the poses made proper rotations (as the
    /// host decodes them) and the joints and skinned vertices.
    fn world_hands(
        &self,
        b: &B,
        request: &Request,
        track: &B::Tensor,
        hands: &BackendHands<B::Tensor>,
    ) -> Result<(B::Tensor, B::Tensor, crate::hand::HandTensors<B::Tensor>)> {
        let tracks: Vec<HandTrack> =
            hands.sides.iter().map(|&side| HandTrack { side, betas: *request.betas(side) }).collect();
        let frames = self.config.frames;
        let translation = b.split(track, &[3, OBJECT_DIM - 3])?.swap_remove(0);
        let wrist = b.add(&b.reshape(&translation, &[frames, 1, 3])?, &hands.r)?;
        let pose = if hands.proper { hands.pose.clone() } else { b.orthonormalize_rot6d(&hands.pose)? };
        let tensors = b.hand_forward(&self.rig, &tracks, &pose, &wrist)?;
        Ok((wrist, pose, tensors))
    }

    /// ProxiRefine: the cues of the decoded hands against the object posed per frame by its
    /// slot `object_slot: [frames, 10]`, then the residuals of R and P (world space, role slots
    /// 0 = left, 1 = right), from the object track `track: [frames, 10]`. Everything runs on the
    /// backend; nothing is read back.
    #[allow(clippy::too_many_arguments)]
    fn refine_hands(
        &self,
        b: &B,
        refine: &ProxiRefine<B>,
        object: &ArticulatedObject,
        request: &Request,
        object_slot: &B::Tensor,
        track: &B::Tensor,
        hands: BackendHands<B::Tensor>,
    ) -> Result<BackendHands<B::Tensor>> {
        let params = ProxiCueParams {
            eta_per_m: self.config.refine.eta,
            mask_below_m: self.config.refine.mask_distance,
        };
        let joints = self.world_hands(b, request, track, &hands)?.2.joints_m;
        let count = hands.sides.len();
        let frames = self.config.frames;
        let soups = b.pose_soups(object, object_slot)?;
        let (cue, _) = b.proximity_cue(&soups, &joints, &params)?;
        let cue = b.reshape(&cue, &[frames, count, HAND_CUE_WIDTH])?;
        let sides = &hands.sides;
        let presence: Vec<f32> =
            SIDES.iter().map(|side| if sides.contains(side) { 1.0 } else { 0.0 }).collect();
        let refined = refine.forward(
            b,
            &to_role_slots(b, &hands.r, sides)?,
            &to_role_slots(b, &hands.pose, sides)?,
            &to_role_slots(b, &cue, sides)?,
            &b.reshape(track, &[1, frames, OBJECT_DIM])?,
            &b.upload(&HostTensor::new(&[1, frames, 2], presence.repeat(frames))?)?,
        )?;
        Ok(BackendHands {
            sides: sides.clone(),
            r: from_role_slots(b, &refined.r, sides)?,
            pose: from_role_slots(b, &refined.pose, sides)?,
            proper: false,
            from: "ProxiRefine's output",
        })
    }

    /// The motion from what was read back of a request's [`Finishing`], with the placement
    /// applied to everything.
    fn assemble(
        &self,
        object: &ArticulatedObject,
        request: &Request,
        finishing: Finishing<B::Tensor>,
        reads: Vec<HostTensor>,
    ) -> Result<Motion> {
        let wanted = finishing.wanted().len();
        if reads.len() != wanted {
            return Err(Error::invalid(
                "generate",
                format!("a read-back of {wanted} tensors returned {}", reads.len()),
            ));
        }
        let Finishing { hands, .. } = finishing;
        let mut read = reads.into_iter();
        let [x, r, pose] = [(); 3].map(|_| read.next().expect("counted"));
        let joints = read.next();
        check_finite("DualFormer's sample", x.data())?;
        let slots = split_slots(&x, &slot_widths(self.config.mani.latent));
        let states: Vec<ObjectState> = slots[4].iter().map(|o| object_state(object, o)).collect();
        check_finite(hands.from, r.data())?;
        check_finite(hands.from, pose.data())?;
        let count = hands.sides.len();
        let placement = request.placement;
        let (rotation, transform) = (placement.rotation_matrix(), placement.transform());
        let mut tracks = [None, None];
        for (h, &side) in hands.sides.iter().enumerate() {
            let mut wrist_m = Vec::with_capacity(states.len());
            let mut poses = Vec::with_capacity(states.len());
            for (i, state) in states.iter().enumerate() {
                let at = i * count + h;
                let r = Vec3::from_slice(&r.data()[3 * at..3 * at + 3]);
                wrist_m.push(transform.transform_point3(state.translation + r));
                let pose = HandPose::from_rot6d(&pose.data()[POSE_ROT6D_LEN * at..][..POSE_ROT6D_LEN])?;
                poses.push(place_pose(&pose, rotation)?);
            }
            let joints_m = joints.as_ref().map(|j| {
                j.data()
                    .chunks_exact(NUM_OUTPUT_JOINTS * 3)
                    .skip(h)
                    .step_by(count)
                    .map(|hand| {
                        std::array::from_fn(|k| {
                            transform.transform_point3(Vec3::from_slice(&hand[3 * k..3 * k + 3]))
                        })
                    })
                    .collect()
            });
            tracks[side_slot(side)] =
                Some(HandMotion { betas: *request.betas(side), wrist_m, poses, joints_m });
        }
        let object_states = states
            .iter()
            .map(|s| {
                ObjectState::new(
                    transform.transform_point3(s.translation),
                    rotation * s.rotation(),
                    s.articulation,
                )
            })
            .collect();
        let [left, right] = tracks;
        Ok(Motion {
            fps: self.config.fps,
            text: request.text.clone(),
            model: self.config.name.clone(),
            seed: request.seed,
            object: MotionObject {
                name: object.name().to_string(),
                origin: match request.object {
                    ObjectSource::Builtin(_) => ObjectOrigin::Builtin,
                    ObjectSource::Object(_) => ObjectOrigin::User,
                },
                placement,
            },
            object_states,
            left,
            right,
        })
    }
}

/// ProxiRefine's role slot of a hand: 0 left, 1 right.
fn side_slot(side: Side) -> usize {
    match side {
        Side::Left => 0,
        Side::Right => 1,
    }
}

/// `x: [frames, hands, w]` (hands in the order of `sides`) in ProxiRefine's role slots
/// `[1, frames, 2, w]` (0 left, 1 right), zeros for an absent hand.
fn to_role_slots<B: ModelBackend>(b: &B, x: &B::Tensor, sides: &[Side]) -> Result<B::Tensor> {
    let [frames, hands, w] = *b.shape(x) else {
        return Err(Error::shape("role slots", format!("[frames, hands, w] expected, got {:?}", b.shape(x))));
    };
    let slots = if sides == SIDES {
        x.clone()
    } else {
        let per_hand = b.split(&b.reshape(x, &[frames, hands * w])?, &vec![w; hands])?;
        let absent = b.full(&[frames, w], 0.0)?;
        let slots: Vec<&B::Tensor> = SIDES
            .iter()
            .map(|side| sides.iter().position(|s| s == side).map_or(&absent, |h| &per_hand[h]))
            .collect();
        b.concat(&slots)?
    };
    b.reshape(&slots, &[1, frames, 2, w])
}

/// The present hands `[frames, hands, w]` (in the order of `sides`) of ProxiRefine's role slots
/// `x: [1, frames, 2, w]`.
fn from_role_slots<B: ModelBackend>(b: &B, x: &B::Tensor, sides: &[Side]) -> Result<B::Tensor> {
    let [1, frames, 2, w] = *b.shape(x) else {
        return Err(Error::shape("role slots", format!("[1, frames, 2, w] expected, got {:?}", b.shape(x))));
    };
    let hands = if sides == SIDES {
        x.clone()
    } else {
        let slots = b.split(&b.reshape(x, &[frames, 2 * w])?, &[w, w])?;
        let kept: Vec<&B::Tensor> = sides.iter().map(|&side| &slots[side_slot(side)]).collect();
        b.concat(&kept)?
    };
    b.reshape(&hands, &[frames, sides.len(), w])
}

/// DualFormer's slot presence `[1, frames, 5]` for single-hand requests: the absent hand's z and
/// R slots are 0, the object slot always 1.
fn slot_presence(hands: Hands, frames: usize) -> HostTensor {
    let row: [f32; SLOT_NAMES.len()] =
        [hands.has(Side::Left), hands.has(Side::Right), hands.has(Side::Left), hands.has(Side::Right), true]
            .map(|p| if p { 1.0 } else { 0.0 });
    HostTensor::new(&[1, frames, SLOT_NAMES.len()], row.repeat(frames)).expect("five slots per frame")
}

/// The sample `x: [1, N, width]` cut into its five slots, each a per-frame list of slices.
fn split_slots<'x>(x: &'x HostTensor, widths: &[usize; 5]) -> Vec<Vec<&'x [f32]>> {
    let width: usize = widths.iter().sum();
    let mut offsets = [0; 5];
    for a in 1..5 {
        offsets[a] = offsets[a - 1] + widths[a - 1];
    }
    (0..5)
        .map(|a| {
            x.data().chunks_exact(width).map(|frame| &frame[offsets[a]..offsets[a] + widths[a]]).collect()
        })
        .collect()
}

/// The object state a DualFormer object slot `[α, β, γ]` stands for
/// ([`ArticulatedObject::state_from_slot`]).
fn object_state(object: &ArticulatedObject, o: &[f32]) -> ObjectState {
    object.state_from_slot(o.try_into().expect("ten numbers a slot"))
}

/// `pose` with its global orient turned by `rotation` (the placement; finger joints are
/// parent-relative and stay).
fn place_pose(pose: &HandPose, rotation: Mat3) -> Result<HandPose> {
    let mut rotations = *pose.rotations();
    rotations[0] = rotation * rotations[0];
    HandPose::from_matrices(rotations)
}

/// Fails if a model output holds NaN or Inf (weights that overflow f32 somewhere).
fn check_finite(what: &str, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::invalid(
            "generation",
            format!("{what} holds a non-finite value ({} at index {i}); the weights overflow f32", values[i]),
        )),
    }
}
