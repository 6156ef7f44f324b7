//! The binary the process tests spawn: exactly `paprl`'s entry point, built inside this
//! package so Cargo hands its path to the tests (`CARGO_BIN_EXE_paprl-under-test`).

fn main() -> std::process::ExitCode {
    paprl::main_entry()
}
