//! `paprl`: the command line (everything is in the library).

fn main() -> std::process::ExitCode {
    paprl::main_entry()
}
