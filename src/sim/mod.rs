//! The safe layer over MuJoCo 2.2: the only module of the crate with `unsafe`.
//!
//! [`Model`] and [`Data`] own their MuJoCo pointers and free them once, in `Drop`. Every
//! call is preceded by the checks MuJoCo itself would turn into a fatal error, MuJoCo's
//! error and warning handlers are replaced (nothing is written to `MUJOCO_LOG.TXT`, nothing
//! waits on stdin), and the warning counters are read after stepping, so that a diverging
//! simulation is an [`SimError::Diverged`] instead of a silent reset or NaNs.

mod ffi {
    #![allow(
        non_upper_case_globals, non_camel_case_types, non_snake_case, dead_code, unused
    )]
    #![allow(clippy::all)]
    include!(concat!(env!("OUT_DIR"), "/mujoco_bindings.rs"));
}

pub mod cpu;
mod data;
mod model;
pub mod process;
mod state;

pub use data::Data;
pub use model::Model;
pub use state::SimState;

use std::ffi::{c_char, CStr};
use std::sync::OnceLock;

/// A geom's type (MuJoCo's `mjtGeom`): the primitives a scene draws, and the rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GeomKind {
    /// An infinite plane, drawn as a finite slab.
    Plane,
    /// A sphere of radius `size[0]`.
    Sphere,
    /// A cylinder of radius `size[0]` and half-length `size[1]` with round ends.
    Capsule,
    /// An ellipsoid of half-axes `size`.
    Ellipsoid,
    /// A cylinder of radius `size[0]` and half-length `size[1]`.
    Cylinder,
    /// A box of half-sizes `size`.
    Box,
    /// A height field, a mesh or a decoration type: MuJoCo's number.
    Other(i32),
}

impl GeomKind {
    /// The kind of MuJoCo's type number `t` (`mjModel::geom_type`).
    pub fn from_mj(t: i32) -> GeomKind {
        match ffi::mjtGeom_::try_from(t) {
            Ok(ffi::mjGEOM_PLANE) => GeomKind::Plane,
            Ok(ffi::mjGEOM_SPHERE) => GeomKind::Sphere,
            Ok(ffi::mjGEOM_CAPSULE) => GeomKind::Capsule,
            Ok(ffi::mjGEOM_ELLIPSOID) => GeomKind::Ellipsoid,
            Ok(ffi::mjGEOM_CYLINDER) => GeomKind::Cylinder,
            Ok(ffi::mjGEOM_BOX) => GeomKind::Box,
            _ => GeomKind::Other(t),
        }
    }
}

/// A geom's shape, as the model defines it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeomShape {
    /// The geom's type.
    pub kind: GeomKind,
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
