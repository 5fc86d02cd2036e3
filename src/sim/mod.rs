//! The safe layer over MuJoCo 2.2: the only module of the crate with `unsafe`.
//!
//! [`Model`] and [`Data`] own their MuJoCo pointers and free them once, in `Drop`. Every
//! call is preceded by the checks MuJoCo itself would turn into a fatal error, MuJoCo's
//! error and warning handlers are replaced (nothing is written to `MUJOCO_LOG.TXT`, nothing
//! waits on stdin), and the warning counters are read after stepping, so that a diverging
//! simulation is an [`SimError::Diverged`] instead of a silent reset or NaNs.

mod ffi {
    #![allow(
        non_upper_case_globals,
        non_camel_case_types,
        non_snake_case,
        dead_code,
        unused
    )]
    #![allow(clippy::all)]
    include!(concat!(env!("OUT_DIR"), "/mujoco_bindings.rs"));
}

pub mod cpu;
pub mod process;
mod state;

pub use state::SimState;

use std::ffi::{c_char, c_int, CStr, CString};
use std::mem::MaybeUninit;
use std::path::Path;
use std::ptr::NonNull;
use std::sync::{Arc, OnceLock};

/// A geom's shape, as the model defines it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeomShape {
    /// MuJoCo's `mjtGeom` number (0 plane, 2 sphere, 3 capsule, 4 ellipsoid, 5 cylinder,
    /// 6 box).
    pub kind: i32,
    /// The size parameters (radius, half-length, half-sizes: by type).
    pub size: [f64; 3],
    /// Red, green, blue, alpha in [0, 1]: the geom's, or its material's where the geom
    /// sets none of its own (as MuJoCo draws it).
    pub rgba: [f32; 4],
    /// The body the geom belongs to (0 is the world).
    pub body: usize,
    /// Whether the colour was set in the model (on the geom, its default class or its
    /// material) rather than left at MuJoCo's default grey.
    pub colored: bool,
}

/// Errors of the simulator layer.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(
        "MuJoCo {found} is loaded, but causil needs MuJoCo 2.2.x (Debian's libmujoco-dev 2.2.2)"
    )]
    Version { found: String },
    #[error("MuJoCo could not load {source_name}: {message}")]
    Load {
        source_name: String,
        message: String,
    },
    #[error("the simulation diverged at t = {time:.3} s: {warning} (MuJoCo reset the state)")]
    Diverged { time: f64, warning: String },
    #[error("MuJoCo reported an error: {0}")]
    Mujoco(String),
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T> = std::result::Result<T, SimError>;

/// Replaces MuJoCo's fatal error handler (which writes MUJOCO_LOG.TXT and waits on
/// stdin). MuJoCo calls it for what it cannot recover from (an allocation that failed, an
/// exhausted stack) and assumes it does not return: it would carry on with a null
/// pointer. So it reports the message and ends the process with exit code 1 through
/// [`process::exit_now`] (see there why not `exit` or a panic); the checks before each
/// call keep every error that can be foreseen out of it.
unsafe extern "C" fn on_error(msg: *const c_char) {
    // SAFETY: MuJoCo passes a NUL-terminated message that lives for the duration of the call.
    let text = unsafe { message_text(msg) };
    eprintln!("error: MuJoCo stopped on a fatal error: {text}");
    process::exit_now(1)
}

/// Replaces MuJoCo's warning printer. Warnings are also counted in `mjData.warning`, which
/// [`Data::step`] reads; the text itself carries nothing more, so it is dropped here.
unsafe extern "C" fn on_warning(_msg: *const c_char) {}

/// # Safety
/// `msg` must be null or point to a NUL-terminated string.
unsafe fn message_text(msg: *const c_char) -> String {
    if msg.is_null() {
        return "unknown error".into();
    }
    // SAFETY: guaranteed by the caller.
    unsafe { CStr::from_ptr(msg) }
        .to_string_lossy()
        .into_owned()
}

/// Installs the handlers and checks the library version, once per process.
fn init() -> Result<()> {
    static INIT: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    INIT.get_or_init(|| {
        // SAFETY: the handler pointers are process globals that MuJoCo reads before it
        // reports; they are written once, here, before any other MuJoCo call of this crate.
        unsafe {
            ffi::mju_user_error = Some(on_error);
            ffi::mju_user_warning = Some(on_warning);
        }
        let found = version();
        if (220..230).contains(&found.0) {
            Ok(())
        } else {
            Err(found.1)
        }
    })
    .clone()
    .map_err(|found| SimError::Version { found })
}

/// The loaded MuJoCo library's version, as a number (222) and as text ("2.2.2").
pub fn version() -> (i32, String) {
    // SAFETY: mj_version and mj_versionString take no arguments and return a number and a
    // pointer to a static string.
    let (number, text) = unsafe { (ffi::mj_version(), message_text(ffi::mj_versionString())) };
    (number, text)
}

/// A compiled MuJoCo model. Immutable after loading, so it is shared between threads
/// (every simulation call takes it as `const mjModel*`).
pub struct Model {
    ptr: NonNull<ffi::mjModel>,
}

// SAFETY: the model is never mutated after loading; MuJoCo only reads it through
// `const mjModel*`, which is safe from several threads at once.
unsafe impl Send for Model {}
// SAFETY: as above, shared references only ever read.
unsafe impl Sync for Model {}

impl Drop for Model {
    fn drop(&mut self) {
        // SAFETY: the pointer came from mj_loadXML, is non-null and is freed only here.
        unsafe { ffi::mj_deleteModel(self.ptr.as_ptr()) }
    }
}

/// Size of the error buffer handed to the XML loader.
const ERROR_LEN: usize = 1000;

impl Model {
    /// Loads an MJCF file from disk (includes and meshes resolve relative to it).
    pub fn from_file(path: &Path) -> Result<Arc<Model>> {
        init()?;
        let name = path.display().to_string();
        if !path.is_file() {
            return Err(SimError::Load {
                source_name: name,
                message: "no such file".into(),
            });
        }
        let c_path = CString::new(path.as_os_str().as_encoded_bytes())
            .map_err(|_| SimError::Invalid(format!("model path {name} contains a NUL byte")))?;
        Self::load(&c_path, None, name)
    }

    /// Compiles an MJCF document held in memory, through MuJoCo's virtual file system
    /// (MuJoCo 2.2 has no string loader).
    pub fn from_xml(xml: &str) -> Result<Arc<Model>> {
        init()?;
        let file_name = c"model.xml";
        let size = c_int::try_from(xml.len())
            .map_err(|_| SimError::Invalid("the MJCF document is larger than 2 GiB".into()))?;
        let mut vfs: Box<MaybeUninit<ffi::mjVFS>> = Box::new_uninit();
        // SAFETY: mj_defaultVFS initialises every field of the (heap-allocated, 2 MB) VFS.
        let mut vfs = unsafe {
            ffi::mj_defaultVFS(vfs.as_mut_ptr());
            vfs.assume_init()
        };
        // SAFETY: the VFS is initialised, the name is NUL-terminated and `size` is the byte
        // length of the buffer that is copied into the slot MuJoCo allocated for it.
        let status = unsafe { ffi::mj_makeEmptyFileVFS(&mut *vfs, file_name.as_ptr(), size) };
        if status != 0 {
            return Err(SimError::Mujoco(format!(
                "the virtual file system refused the model (status {status})"
            )));
        }
        // SAFETY: slot 0 was just allocated with `size` bytes; source and target do not overlap.
        unsafe {
            let target = vfs.filedata[0] as *mut u8;
            std::ptr::copy_nonoverlapping(xml.as_ptr(), target, xml.len());
        }
        let model = Self::load(file_name, Some(&vfs), "MJCF string".into());
        // SAFETY: the VFS was initialised by mj_defaultVFS and its files are freed once here.
        unsafe { ffi::mj_deleteVFS(&mut *vfs) };
        model
    }

    fn load(file: &CStr, vfs: Option<&ffi::mjVFS>, source_name: String) -> Result<Arc<Model>> {
        let mut error = [0 as c_char; ERROR_LEN];
        let vfs_ptr = vfs.map_or(std::ptr::null(), |v| v as *const ffi::mjVFS);
        // SAFETY: `file` is NUL-terminated, `vfs_ptr` is null or an initialised VFS, and the
        // error buffer holds ERROR_LEN bytes, the size passed.
        let raw = unsafe {
            ffi::mj_loadXML(
                file.as_ptr(),
                vfs_ptr,
                error.as_mut_ptr(),
                ERROR_LEN as c_int,
            )
        };
        match NonNull::new(raw) {
            Some(ptr) => Ok(Arc::new(Model { ptr })),
            None => {
                // SAFETY: MuJoCo wrote a NUL-terminated message into the zeroed buffer.
                let message = unsafe { message_text(error.as_ptr()) };
                Err(SimError::Load {
                    source_name,
                    message: message.trim().to_string(),
                })
            }
        }
    }

    fn raw(&self) -> &ffi::mjModel {
        // SAFETY: the pointer is valid for the model's lifetime and never mutated.
        unsafe { self.ptr.as_ref() }
    }

    fn count(n: c_int) -> usize {
        usize::try_from(n).expect("MuJoCo sizes are non-negative")
    }

    /// Number of generalised coordinates.
    pub fn nq(&self) -> usize {
        Self::count(self.raw().nq)
    }
    /// Number of degrees of freedom.
    pub fn nv(&self) -> usize {
        Self::count(self.raw().nv)
    }
    /// Number of actuators.
    pub fn nu(&self) -> usize {
        Self::count(self.raw().nu)
    }
    /// Number of actuator activations.
    pub fn na(&self) -> usize {
        Self::count(self.raw().na)
    }
    /// Number of bodies, the world included.
    pub fn nbody(&self) -> usize {
        Self::count(self.raw().nbody)
    }
    /// Number of joints.
    pub fn njnt(&self) -> usize {
        Self::count(self.raw().njnt)
    }
    /// Number of geoms.
    pub fn ngeom(&self) -> usize {
        Self::count(self.raw().ngeom)
    }

    /// Every geom's shape: MuJoCo's type number (`mjtGeom`: 0 plane, 2 sphere, 3 capsule,
    /// 4 ellipsoid, 5 cylinder, 6 box, ...), its three size parameters and its colour.
    pub fn geom_shapes(&self) -> Vec<GeomShape> {
        let (m, n) = (self.raw(), self.ngeom());
        let nmat = Self::count(m.nmat);
        // SAFETY: MuJoCo allocates geom_type, geom_bodyid, geom_matid (ngeom each),
        // geom_size (ngeom x 3), geom_rgba (ngeom x 4) and mat_rgba (nmat x 4) with the
        // model, which outlives these borrows.
        let (kind, body, matid, size, rgba, mat_rgba) = unsafe {
            (
                std::slice::from_raw_parts(m.geom_type, n),
                std::slice::from_raw_parts(m.geom_bodyid, n),
                std::slice::from_raw_parts(m.geom_matid, n),
                std::slice::from_raw_parts(m.geom_size, 3 * n),
                std::slice::from_raw_parts(m.geom_rgba, 4 * n),
                std::slice::from_raw_parts(m.mat_rgba, 4 * nmat),
            )
        };
        // MuJoCo's default geom colour, which a material overrides.
        const DEFAULT_RGBA: [f32; 4] = [0.5, 0.5, 0.5, 1.0];
        (0..n)
            .map(|g| {
                let own = [
                    rgba[4 * g],
                    rgba[4 * g + 1],
                    rgba[4 * g + 2],
                    rgba[4 * g + 3],
                ];
                let material = usize::try_from(matid[g])
                    .ok()
                    .filter(|&k| k < nmat)
                    .map(|k| [0, 1, 2, 3].map(|i| mat_rgba[4 * k + i]));
                let (rgba, colored) = match material {
                    Some(color) if own == DEFAULT_RGBA => (color, true),
                    _ => (own, own != DEFAULT_RGBA),
                };
                GeomShape {
                    kind: kind[g],
                    size: [size[3 * g], size[3 * g + 1], size[3 * g + 2]],
                    rgba,
                    body: usize::try_from(body[g]).unwrap_or(0),
                    colored,
                }
            })
            .collect()
    }
    /// The physics timestep in seconds.
    pub fn timestep(&self) -> f64 {
        self.raw().opt.timestep
    }

    /// The reference configuration `qpos0` (nq).
    pub fn qpos0(&self) -> &[f64] {
        // SAFETY: qpos0 holds nq numbers for the model's lifetime.
        unsafe { std::slice::from_raw_parts(self.raw().qpos0, self.nq()) }
    }

    /// Control range `(low, high)` of each actuator; `None` where it is not limited.
    pub fn ctrl_range(&self) -> Vec<Option<(f64, f64)>> {
        let m = self.raw();
        (0..self.nu())
            .map(|i| {
                // SAFETY: both arrays hold nu (x2) entries; i < nu.
                let (limited, low, high) = unsafe {
                    (
                        *m.actuator_ctrllimited.add(i),
                        *m.actuator_ctrlrange.add(2 * i),
                        *m.actuator_ctrlrange.add(2 * i + 1),
                    )
                };
                (limited != 0).then_some((low, high))
            })
            .collect()
    }

    /// Gear ratio (first component) of each actuator.
    pub fn actuator_gear(&self) -> Vec<f64> {
        let m = self.raw();
        // SAFETY: actuator_gear holds nu x 6 numbers; i < nu.
        (0..self.nu())
            .map(|i| unsafe { *m.actuator_gear.add(6 * i) })
            .collect()
    }

    /// Total mass of each body (nbody).
    pub fn body_mass(&self) -> &[f64] {
        // SAFETY: body_mass holds nbody numbers for the model's lifetime.
        unsafe { std::slice::from_raw_parts(self.raw().body_mass, self.nbody()) }
    }

    /// Whether the model integrates with RK4 (otherwise Euler or implicit).
    pub fn integrator_name(&self) -> &'static str {
        match self.raw().opt.integrator as u32 {
            ffi::mjINT_EULER => "Euler",
            ffi::mjINT_RK4 => "RK4",
            _ => "implicit",
        }
    }

    fn name(&self, kind: ffi::mjtObj, id: usize) -> String {
        // SAFETY: id is below the object count checked by the callers; MuJoCo returns null
        // or a NUL-terminated name inside the model's name buffer.
        unsafe {
            let ptr = ffi::mj_id2name(self.raw(), kind as c_int, id as c_int);
            if ptr.is_null() {
                String::new()
            } else {
                CStr::from_ptr(ptr).to_string_lossy().into_owned()
            }
        }
    }

    /// The name of every joint, in order (empty where unnamed).
    pub fn joint_names(&self) -> Vec<String> {
        (0..self.njnt())
            .map(|j| self.name(ffi::mjOBJ_JOINT, j))
            .collect()
    }

    /// The name of every body, in order.
    pub fn body_names(&self) -> Vec<String> {
        (0..self.nbody())
            .map(|b| self.name(ffi::mjOBJ_BODY, b))
            .collect()
    }

    /// Each actuator's transmission, as the name of the joint or site it drives (empty for
    /// any other transmission).
    pub fn actuator_targets(&self) -> Vec<String> {
        let m = self.raw();
        let nsite = Self::count(m.nsite);
        (0..self.nu())
            .map(|i| {
                // SAFETY: actuator_trntype holds nu entries and actuator_trnid nu x 2; i < nu.
                let (kind, id) =
                    unsafe { (*m.actuator_trntype.add(i), *m.actuator_trnid.add(2 * i)) };
                match (kind as u32, usize::try_from(id)) {
                    (ffi::mjTRN_JOINT, Ok(j)) if j < self.njnt() => self.name(ffi::mjOBJ_JOINT, j),
                    (ffi::mjTRN_SITE, Ok(s)) if s < nsite => self.name(ffi::mjOBJ_SITE, s),
                    _ => String::new(),
                }
            })
            .collect()
    }

    /// The index of the geom with this name.
    pub fn geom_id(&self, name: &str) -> Option<usize> {
        (0..self.ngeom()).find(|&g| self.name(ffi::mjOBJ_GEOM, g) == name)
    }
}

/// Simulation data for one [`Model`]: owns its `mjData` and keeps the model alive.
pub struct Data {
    ptr: NonNull<ffi::mjData>,
    model: Arc<Model>,
}

// SAFETY: mjData is plain memory owned by this value alone; moving it to another thread is
// fine, and the shared model is Sync.
unsafe impl Send for Data {}
// SAFETY: every `&self` method only reads the data; all mutation (stepping, writing
// state) takes `&mut self`, so shared references never race with a write.
unsafe impl Sync for Data {}

impl Drop for Data {
    fn drop(&mut self) {
        // SAFETY: the pointer came from mj_makeData, is non-null and is freed only here.
        unsafe { ffi::mj_deleteData(self.ptr.as_ptr()) }
    }
}

/// The warnings that mean the state is no longer usable.
const DIVERGENCE_WARNINGS: [(u32, &str); 4] = [
    (ffi::mjWARN_BADQPOS, "bad number in qpos"),
    (ffi::mjWARN_BADQVEL, "bad number in qvel"),
    (ffi::mjWARN_BADQACC, "bad number in qacc"),
    (ffi::mjWARN_BADCTRL, "bad number in ctrl"),
];

macro_rules! field_slices {
    ($($(#[$doc:meta])* $get:ident, $get_mut:ident, $field:ident, $len:ident;)*) => {$(
        $(#[$doc])*
        pub fn $get(&self) -> &[f64] {
            let len = self.model.$len();
            // SAFETY: MuJoCo allocates this array with `len` numbers for the data's lifetime.
            unsafe { std::slice::from_raw_parts(self.raw().$field, len) }
        }
        $(#[$doc])*
        pub fn $get_mut(&mut self) -> &mut [f64] {
            let len = self.model.$len();
            // SAFETY: as above; `&mut self` makes this the only live reference.
            unsafe { std::slice::from_raw_parts_mut(self.raw_mut().$field, len) }
        }
    )*};
}

impl Data {
    /// Allocates data for `model`, in its reference configuration.
    pub fn new(model: &Arc<Model>) -> Result<Data> {
        // SAFETY: the model pointer is valid; mj_makeData returns null on failure.
        let raw = unsafe { ffi::mj_makeData(model.raw()) };
        let ptr = NonNull::new(raw)
            .ok_or_else(|| SimError::Mujoco("mj_makeData could not allocate".into()))?;
        Ok(Data {
            ptr,
            model: Arc::clone(model),
        })
    }

    /// The model this data simulates.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    fn raw(&self) -> &ffi::mjData {
        // SAFETY: the pointer is valid for the data's lifetime.
        unsafe { self.ptr.as_ref() }
    }

    fn raw_mut(&mut self) -> &mut ffi::mjData {
        // SAFETY: the pointer is valid and `&mut self` is exclusive.
        unsafe { self.ptr.as_mut() }
    }

    field_slices! {
        /// Generalised positions (nq).
        qpos, qpos_mut, qpos, nq;
        /// Generalised velocities (nv).
        qvel, qvel_mut, qvel, nv;
        /// Controls (nu).
        ctrl, ctrl_mut, ctrl, nu;
        /// Actuator activations (na).
        act, act_mut, act, na;
        /// The accelerations the constraint solver starts from (nv).
        qacc_warmstart, qacc_warmstart_mut, qacc_warmstart, nv;
    }

    /// Simulated time in seconds.
    pub fn time(&self) -> f64 {
        self.raw().time
    }

    /// Sets the simulated time.
    pub fn set_time(&mut self, time: f64) {
        self.raw_mut().time = time;
    }

    /// Cartesian position of a body's frame, as of the last forward pass.
    pub fn xpos(&self, body: usize) -> [f64; 3] {
        assert!(body < self.model.nbody(), "body {body} out of range");
        // SAFETY: xpos holds nbody x 3 numbers; body < nbody.
        let p = unsafe { std::slice::from_raw_parts(self.raw().xpos.add(3 * body), 3) };
        [p[0], p[1], p[2]]
    }

    /// Every geom's position (3) and rotation matrix (3 x 3, row-major) in the world
    /// frame, as of the last forward pass.
    pub fn geom_poses(&self) -> Vec<([f64; 3], [f64; 9])> {
        let n = self.model.ngeom();
        // SAFETY: geom_xpos holds ngeom x 3 numbers and geom_xmat ngeom x 9 for the data's
        // lifetime.
        let (pos, mat) = unsafe {
            (
                std::slice::from_raw_parts(self.raw().geom_xpos, 3 * n),
                std::slice::from_raw_parts(self.raw().geom_xmat, 9 * n),
            )
        };
        (0..n)
            .map(|g| {
                let mut m = [0.0; 9];
                m.copy_from_slice(&mat[9 * g..9 * g + 9]);
                ([pos[3 * g], pos[3 * g + 1], pos[3 * g + 2]], m)
            })
            .collect()
    }

    /// The pose of body `body` in the world frame: position and unit quaternion
    /// (w, x, y, z), valid after a forward pass; None for a body the model lacks.
    pub fn body_pose(&self, body: usize) -> Option<([f64; 3], [f64; 4])> {
        if body >= self.model.nbody() {
            return None;
        }
        // SAFETY: xpos holds nbody x 3 numbers and xquat nbody x 4 for the data's
        // lifetime, and body < nbody.
        let (pos, quat) = unsafe {
            (
                std::slice::from_raw_parts(self.raw().xpos.add(3 * body), 3),
                std::slice::from_raw_parts(self.raw().xquat.add(4 * body), 4),
            )
        };
        Some((
            [pos[0], pos[1], pos[2]],
            [quat[0], quat[1], quat[2], quat[3]],
        ))
    }

    /// External contact forces on each body (nbody x 6), valid after
    /// [`Data::rne_post_constraint`].
    pub fn cfrc_ext(&self) -> &[f64] {
        let len = 6 * self.model.nbody();
        // SAFETY: cfrc_ext holds nbody x 6 numbers for the data's lifetime.
        unsafe { std::slice::from_raw_parts(self.raw().cfrc_ext, len) }
    }

    /// The geom pairs in contact, as found by the collision pass of the last physics step
    /// (or forward pass).
    pub fn contacts(&self) -> Vec<[usize; 2]> {
        let d = self.raw();
        let n = usize::try_from(d.ncon).unwrap_or(0);
        if n == 0 {
            return Vec::new();
        }
        // SAFETY: MuJoCo keeps the ncon active contacts at the start of the contact array,
        // which it allocates for at least that many with the data.
        let contacts = unsafe { std::slice::from_raw_parts(d.contact, n) };
        contacts
            .iter()
            .map(|c| [c.geom1 as usize, c.geom2 as usize])
            .collect()
    }

    fn divergence_count(&self) -> c_int {
        let warnings = &self.raw().warning;
        DIVERGENCE_WARNINGS
            .iter()
            .map(|&(w, _)| warnings[w as usize].number)
            .sum()
    }

    fn check_divergence(&self, before: c_int) -> Result<()> {
        if self.divergence_count() == before {
            return Ok(());
        }
        let warnings = &self.raw().warning;
        let which = DIVERGENCE_WARNINGS
            .iter()
            .find(|&&(w, _)| warnings[w as usize].number > 0)
            .map_or("unknown", |&(_, text)| text);
        Err(SimError::Diverged {
            time: self.time(),
            warning: which.to_string(),
        })
    }

    /// Advances the simulation by `n` physics steps. A diverged simulation (NaN or huge
    /// numbers in the state, which MuJoCo answers by resetting) is an error.
    pub fn step(&mut self, n: usize) -> Result<()> {
        let before = self.divergence_count();
        for _ in 0..n {
            // SAFETY: model and data pointers are valid and belong together (the data was
            // made for this model); `&mut self` gives exclusive access to the data.
            unsafe { ffi::mj_step(self.model.raw(), self.ptr.as_ptr()) };
        }
        self.check_divergence(before)
    }

    /// Recomputes every derived quantity from the state, without integrating.
    pub fn forward(&mut self) -> Result<()> {
        let before = self.divergence_count();
        // SAFETY: as in `step`.
        unsafe { ffi::mj_forward(self.model.raw(), self.ptr.as_ptr()) };
        self.check_divergence(before)
    }

    /// Computes `cfrc_ext` (and the other post-constraint body forces).
    pub fn rne_post_constraint(&mut self) {
        // SAFETY: as in `step`.
        unsafe { ffi::mj_rnePostConstraint(self.model.raw(), self.ptr.as_ptr()) };
    }

    /// Resets the data to the model's reference configuration and clears the warnings.
    pub fn reset(&mut self) {
        // SAFETY: as in `step`.
        unsafe { ffi::mj_resetData(self.model.raw(), self.ptr.as_ptr()) };
    }

    fn write_state(&mut self, state: &SimState) {
        self.set_time(state.time);
        self.qpos_mut().copy_from_slice(&state.qpos);
        self.qvel_mut().copy_from_slice(&state.qvel);
        self.act_mut().copy_from_slice(&state.act);
        self.ctrl_mut().copy_from_slice(&state.ctrl);
        self.qacc_warmstart_mut()
            .copy_from_slice(&state.qacc_warmstart);
    }

    /// The full simulator state: enough to continue bit for bit from here.
    pub fn capture(&self) -> SimState {
        SimState {
            time: self.time(),
            qpos: self.qpos().to_vec(),
            qvel: self.qvel().to_vec(),
            act: self.act().to_vec(),
            ctrl: self.ctrl().to_vec(),
            qacc_warmstart: self.qacc_warmstart().to_vec(),
        }
    }

    /// Restores a captured state (checked against this model's sizes and for finite
    /// numbers) and recomputes the derived quantities. The forward pass normalises
    /// quaternions in qpos and overwrites the warm start, so the state is written again
    /// after it: the next step then matches the original run bit for bit.
    pub fn restore(&mut self, state: &SimState) -> Result<()> {
        state.check(&self.model)?;
        self.write_state(state);
        self.forward()?;
        self.write_state(state);
        Ok(())
    }
}
