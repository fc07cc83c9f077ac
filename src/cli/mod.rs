//! What the subcommands share, none of it a command: writing to stdout, tables, progress lines,
//! the async runtime and signals, the network flags and client sessions, where the datasets are,
//! reading a sweep file, a sweep's estimate shown before it runs.

pub mod data_dir;
pub mod estimate;
pub mod net;
pub mod num;
pub mod out;
pub mod progress;
pub mod runtime;
pub mod sweep_file;
pub mod table;
