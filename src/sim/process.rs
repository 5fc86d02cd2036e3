//! Ending the process at once, for the two places where neither returning nor unwinding
//! is safe: MuJoCo's fatal error handler (MuJoCo carries on with null pointers if it
//! returns, and unwinding through its C frames is undefined behaviour) and a second
//! Ctrl-C (the first one's clean stop is still running on another thread).
//!
//! `std::process::exit` is not enough there: it runs the C library's `atexit` handlers,
//! among them libtorch's static destructors, while another thread may be inside libtorch
//! (a second Ctrl-C during autograd panicked that way). `_exit` runs nothing: the kernel
//! closes the files and frees the memory, and a file being written stays as it was (a
//! recording in progress is a `.partial` file, never the named output).

use std::ffi::c_int;

extern "C" {
    /// POSIX `_exit(2)`, from the C library every Rust program on Linux links.
    fn _exit(status: c_int) -> !;
}

/// Ends the process now with exit code `code`, running no destructor or exit handler.
pub fn exit_now(code: i32) -> ! {
    // SAFETY: `_exit` takes a plain integer, is async-signal-safe, and never returns;
    // it touches no memory of this process, so no Rust invariant can be observed broken.
    unsafe { _exit(code) }
}
