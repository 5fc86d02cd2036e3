//! Shared output helpers: text and JSON to stdout, progress bars to stderr.
//!
//! Standard output is written through [`outln!`], never `println!` (which panics when the
//! reader has gone or the disk is full): a write error becomes a [`StdoutError`], which
//! `main` turns into a quiet exit for a closed pipe (`causil ... | head`) and an error
//! message for anything else (`> /dev/full`).

use std::io::Write;

use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

/// A failed write to standard output.
#[derive(Debug, thiserror::Error)]
#[error("writing to standard output: {0}")]
pub struct StdoutError(pub std::io::Error);

/// Writes one line to stdout, flushed.
pub fn write_line(args: std::fmt::Arguments<'_>) -> Result<(), StdoutError> {
    let mut out = std::io::stdout().lock();
    out.write_fmt(args)
        .and_then(|()| out.write_all(b"\n"))
        .and_then(|()| out.flush())
        .map_err(StdoutError)
}

/// `println!` that returns the write's error (with `?`) instead of panicking.
macro_rules! outln {
    () => {
        $crate::cli::output::write_line(format_args!(""))?
    };
    ($($arg:tt)*) => {
        $crate::cli::output::write_line(format_args!($($arg)*))?
    };
}
pub(crate) use outln;

/// Prints a value as pretty JSON on stdout.
pub fn print_json(value: &impl Serialize) -> anyhow::Result<()> {
    outln!("{}", serde_json::to_string_pretty(value)?);
    Ok(())
}

/// A flat record's fields on one line: its text fields (which robot, say) first as labels,
/// then `name value` for each other field in the order of their names; numbers from 100 up
/// without decimals, smaller ones to three.
pub fn fields_line(value: &impl Serialize) -> anyhow::Result<String> {
    use serde_json::Value;
    let Value::Object(fields) = serde_json::to_value(value)? else {
        anyhow::bail!("not a record of named fields");
    };
    let labels = fields
        .values()
        .filter_map(Value::as_str)
        .map(str::to_string);
    let numbers = fields
        .iter()
        .filter(|(_, v)| !v.is_string())
        .map(|(k, v)| match v {
            Value::Number(n) => match (n.as_u64(), n.as_f64()) {
                (Some(u), _) => format!("{k} {u}"),
                (None, Some(x)) if x.abs() >= 100.0 => format!("{k} {x:.0}"),
                (None, Some(x)) => format!("{k} {x:.3}"),
                (None, None) => format!("{k} {n}"),
            },
            other => format!("{k} {other}"),
        });
    Ok(labels.chain(numbers).collect::<Vec<_>>().join("   "))
}

/// Progress on stderr: a bar on a terminal; elsewhere (a SLURM log, a notebook, CI) a
/// plain line every [`PLAIN_EVERY`], and at the end.
pub struct Progress {
    bar: ProgressBar,
    /// When the last plain line was printed, and at which position; None on a terminal.
    plain: Option<std::sync::Mutex<(std::time::Instant, u64)>>,
    start: std::time::Instant,
}

/// How often a plain progress line is printed.
pub const PLAIN_EVERY: std::time::Duration = std::time::Duration::from_secs(5);

/// A progress display of `len` steps named `what`.
pub fn progress(len: u64, what: &str) -> Progress {
    use std::io::IsTerminal;
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} {msg} (eta {eta})",
        )
        .expect("valid progress template"),
    );
    bar.set_prefix(what.to_string());
    let now = std::time::Instant::now();
    let terminal = std::io::stderr().is_terminal();
    Progress {
        plain: (!terminal).then(|| std::sync::Mutex::new((now, 0))),
        bar,
        start: now,
    }
}

impl Progress {
    /// Sets the position.
    pub fn set_position(&self, pos: u64) {
        self.bar.set_position(pos);
        self.tick(false);
    }

    /// Advances the position.
    pub fn inc(&self, delta: u64) {
        self.bar.inc(delta);
        self.tick(false);
    }

    /// Sets the total.
    pub fn set_length(&self, len: u64) {
        self.bar.set_length(len);
    }

    /// Sets the message after the counts.
    pub fn set_message(&self, msg: String) {
        self.bar.set_message(msg);
    }

    /// Sets the name before the bar.
    pub fn set_prefix(&self, prefix: String) {
        self.bar.set_prefix(prefix);
    }

    /// Prints a line above the bar (or plainly).
    pub fn println(&self, line: String) {
        if self.plain.is_some() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    /// Removes the bar; off a terminal, prints the final counts.
    pub fn finish_and_clear(&self) {
        self.tick(true);
        self.bar.finish_and_clear();
    }

    /// Off a terminal, prints the counts if [`PLAIN_EVERY`] has passed since the last line
    /// (or, with `force`, at the end of work that lasted that long, if they changed).
    fn tick(&self, force: bool) {
        let Some(last) = &self.plain else { return };
        let mut last = last.lock().unwrap_or_else(|p| p.into_inner());
        let b = &self.bar;
        let due = last.0.elapsed() >= PLAIN_EVERY;
        let long = self.start.elapsed() >= PLAIN_EVERY;
        if due || (force && long && b.position() != last.1) {
            *last = (std::time::Instant::now(), b.position());
            let msg = b.message();
            eprintln!(
                "{} {}/{} {}[{:.0} s]",
                b.prefix(),
                b.position(),
                b.length().unwrap_or(0),
                if msg.is_empty() {
                    String::new()
                } else {
                    format!("{msg} ")
                },
                self.start.elapsed().as_secs_f64()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    #[derive(serde::Serialize)]
    struct Measured {
        ratio: f64,
        env: &'static str,
        steps_per_s: f64,
        threads: usize,
        identical: bool,
    }

    #[test]
    fn a_record_prints_its_labels_first_then_its_numbers_by_name() {
        let line = super::fields_line(&Measured {
            ratio: 0.98765,
            env: "ant",
            steps_per_s: 12345.6,
            threads: 2,
            identical: true,
        })
        .unwrap();
        assert_eq!(
            line,
            "ant   identical true   ratio 0.988   steps_per_s 12346   threads 2"
        );
        assert!(super::fields_line(&[1.0, 2.0]).is_err());
    }
}
