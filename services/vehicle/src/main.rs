//! The `roadprof-vehicle` binary; see the library docs for what it does.

fn main() {
    std::process::exit(roadprof_vehicle::cli_main(std::env::args()));
}
