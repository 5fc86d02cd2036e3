//! [`Model`]: a compiled MuJoCo model, loaded once and shared between threads.

use std::ffi::{c_char, c_int, CStr, CString};
use std::mem::MaybeUninit;
use std::path::Path;
use std::ptr::NonNull;
use std::sync::Arc;

use super::*;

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

/// The model's sizes as `usize` accessors, one per `mjModel` count field of that name.
macro_rules! counts {
    ($($(#[$doc:meta])* $field:ident;)*) => {
        $(
            $(#[$doc])*
            pub fn $field(&self) -> usize {
                Self::count(self.raw().$field)
            }
        )*
    };
}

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

    pub(super) fn raw(&self) -> &ffi::mjModel {
        // SAFETY: the pointer is valid for the model's lifetime and never mutated.
        unsafe { self.ptr.as_ref() }
    }

    pub(super) fn count(n: c_int) -> usize {
        usize::try_from(n).expect("MuJoCo sizes are non-negative")
    }

    counts! {
        /// Number of generalised coordinates.
        nq;
        /// Number of degrees of freedom.
        nv;
        /// Number of actuators.
        nu;
        /// Number of actuator activations.
        na;
        /// Number of bodies, the world included.
        nbody;
        /// Number of joints.
        njnt;
        /// Number of geoms.
        ngeom;
    }

    /// Every geom's shape: its type, its three size parameters and its colour.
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
                    kind: GeomKind::from_mj(kind[g]),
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
