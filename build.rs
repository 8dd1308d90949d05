use std::path::Path;
use std::process::Command;

fn main() {
    // The binary and test executables must load the libpython pyo3 was built against
    // (the pyenv one), not the system libpython that sits first in the loader path.
    pyo3_build_config::add_libpython_rpath_link_args();

    // The code version experiment records name: the source this binary was built from, which a copied
    // binary keeps, not whatever the tree beside it holds when it runs.
    let version = Command::new("git")
        .args(["describe", "--always", "--dirty", "--tags"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=ETCLIP_CODE_VERSION={version}");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=Cargo.toml");
    println!("cargo:rerun-if-changed=src");
    // a commit moves the branch's ref and rewrites the index
    for git in [".git/HEAD", ".git/index", ".git/refs/heads"] {
        if Path::new(git).exists() {
            println!("cargo:rerun-if-changed={git}");
        }
    }
}
