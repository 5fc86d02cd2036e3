//! Generates Rust bindings to Debian's MuJoCo 2.2 (`libmujoco-dev`) with bindgen and links
//! `libmujoco`, and links Debian's mimalloc (`libmimalloc-dev`) ahead of the C library, so
//! that its `malloc` serves the whole process, libtorch included: glibc's malloc spends
//! about a tenth of a training step on the tensors libtorch allocates and frees each step
//! (BC 0.86 -> 0.78 ms per step). A missing header, library or libclang stops the build
//! with the apt line that fixes it.

use std::path::{Path, PathBuf};

const APT_HINT: &str = "install the build dependencies with:\n    \
     sudo apt-get install --no-install-recommends libmujoco-dev libmimalloc-dev libclang1-14 libclang-common-14-dev\n\
     (or run scripts/setup.sh, which installs everything causil needs)";

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=MUJOCO_INCLUDE_DIR");
    println!("cargo:rerun-if-env-changed=MUJOCO_LIB_DIR");

    let include = std::env::var("MUJOCO_INCLUDE_DIR").unwrap_or_else(|_| "/usr/include".into());
    let header = Path::new(&include).join("mujoco/mujoco.h");
    if !header.exists() {
        fail(&format!("MuJoCo header {} not found", header.display()));
    }
    if let Ok(dir) = std::env::var("MUJOCO_LIB_DIR") {
        println!("cargo:rustc-link-search=native={dir}");
    }
    // mimalloc first on the link line, so that it, not the C library, defines malloc.
    let multiarch = format!("/usr/lib/{}-linux-gnu", std::env::consts::ARCH);
    if !["/usr/lib", "/usr/local/lib", multiarch.as_str()]
        .iter()
        .any(|dir| Path::new(dir).join("libmimalloc.so").exists())
    {
        fail("mimalloc (libmimalloc.so) not found");
    }
    println!("cargo:rustc-link-lib=dylib=mimalloc");
    println!("cargo:rustc-link-lib=dylib=mujoco");
    println!("cargo:rerun-if-changed={}", header.display());

    let bindings = std::panic::catch_unwind(|| {
        bindgen::Builder::default()
            .header(header.to_string_lossy())
            .clang_arg(format!("-I{include}"))
            .allowlist_function("mj.*")
            .allowlist_type("mj.*")
            .allowlist_var("mj.*")
            .default_enum_style(bindgen::EnumVariation::Consts)
            .prepend_enum_name(false)
            .derive_default(false)
            .layout_tests(false)
            .generate()
    });
    let bindings = match bindings {
        Ok(Ok(b)) => b,
        Ok(Err(e)) => fail(&format!("bindgen could not parse the MuJoCo headers: {e}")),
        Err(_) => fail("bindgen could not load libclang"),
    };
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    bindings
        .write_to_file(out.join("mujoco_bindings.rs"))
        .expect("write bindings to OUT_DIR");
}

fn fail(problem: &str) -> ! {
    eprintln!("\nerror: {problem}\n{APT_HINT}\n");
    std::process::exit(1);
}
