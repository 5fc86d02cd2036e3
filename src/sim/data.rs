//! [`Data`]: the simulation state of one [`Model`], stepped, read and restored.

use std::ffi::c_int;
use std::ptr::NonNull;
use std::sync::Arc;

use super::*;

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
