//! `momart-learn`: training data, policies and error detectors (issue 7 onward).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use momart_learning::data::{DatasetCache, SequenceSampler, build_cache, split_by_episode};

#[derive(Parser)]
#[command(name = "momart-learn", version, about = "Imitation learning from recorded momart episodes")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Decode a dataset folder's episodes once into a cache file that training reads
    Cache {
        /// The dataset folder (episodes and index.json)
        dir: PathBuf,
        /// The cache file [default: DIR/train.cache]
        #[arg(long)]
        out: Option<PathBuf>,
        /// Cache failed episodes too (the paper trains on successes only)
        #[arg(long)]
        all: bool,
    },
    /// Measure the loader alone: batches of windows per second from a cache
    BenchLoader {
        /// The cache file
        cache: PathBuf,
        /// Steps per window
        #[arg(long, default_value_t = 50)]
        seq_len: usize,
        /// Windows per batch
        #[arg(long, default_value_t = 8)]
        batch: usize,
        /// Batches to read
        #[arg(long, default_value_t = 200)]
        batches: usize,
        /// Keys to read (comma-separated) [default: every key]
        #[arg(long, value_delimiter = ',')]
        keys: Vec<String>,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Cache { dir, out, all } => {
            let out = out.unwrap_or_else(|| dir.join("train.cache"));
            let bar = indicatif::ProgressBar::new_spinner();
            let start = Instant::now();
            let header = build_cache(&dir, &out, all, |file| bar.set_message(format!("caching {file}")))
                .with_context(|| format!("cannot cache {}", dir.display()))?;
            bar.finish_and_clear();
            let bytes = std::fs::metadata(&out)?.len();
            println!(
                "{}: {} episodes, {} steps, {} keys, {:.1} MB in {:.1} s",
                out.display(),
                header.episodes.len(),
                header.total_steps,
                header.keys.len(),
                bytes as f64 / 1e6,
                start.elapsed().as_secs_f64()
            );
        }
        Command::BenchLoader { cache, seq_len, batch, batches, keys } => {
            let cache = DatasetCache::open(&cache)?;
            if !cache.is_current() {
                eprintln!("note: the dataset folder changed since this cache was built");
            }
            let keys: Vec<String> =
                if keys.is_empty() { cache.header().keys.iter().map(|k| k.name.clone()).collect() } else { keys };
            let names: Vec<&str> = keys.iter().map(String::as_str).collect();
            let (train, _) = split_by_episode(&cache, 10, 0);
            let mut sampler = SequenceSampler::new(&cache, &train, &names, seq_len, 0)?;
            let frame_bytes: u64 = names.iter().map(|k| cache.key(k).map(|k| k.frame_bytes)).sum::<Result<u64, _>>()?;
            let start = Instant::now();
            for _ in 0..batches {
                std::hint::black_box(sampler.next_batch(&cache, batch)?);
            }
            let secs = start.elapsed().as_secs_f64();
            let steps = (batches * batch * seq_len) as f64;
            println!(
                "{batches} batches of {batch} x {seq_len} steps ({} keys): {:.1} batches/s, {:.0} steps/s, {:.0} MB/s",
                names.len(),
                batches as f64 / secs,
                steps / secs,
                steps * frame_bytes as f64 / secs / 1e6
            );
        }
    }
    Ok(())
}
