//! Logs: `tracing` to stderr, every line carrying the process's role and id, as text for people or
//! JSON lines (`--log-format json`) for machines.

use std::fmt;
use tracing::field::{Field, Visit};
use tracing::{Event, Subscriber};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// How log lines look (`text` or `json`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum LogFormat {
    /// `time LEVEL role id target: message key=value`.
    #[default]
    Text,
    /// One JSON object per line: timestamp, level, role, id, target, message, fields.
    Json,
}

impl std::str::FromStr for LogFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "text" => Ok(LogFormat::Text),
            "json" => Ok(LogFormat::Json),
            _ => Err(format!("{s:?}: expected text or json")),
        }
    }
}

impl std::fmt::Display for LogFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LogFormat::Text => "text",
            LogFormat::Json => "json",
        })
    }
}

/// Who is logging.
#[derive(Debug, Clone)]
pub struct Identity {
    /// `learner`, `actor`, `replay`, ...
    pub role: String,
    /// Its name: `actor-3`, `replay-0`, ...
    pub id: String,
}

/// Expands `{hostname}` in a role id (for replicas that share one command line: the pod or container
/// name tells them apart).
pub fn expand_id(id: &str) -> Result<String, String> {
    if !id.contains("{hostname}") {
        return Ok(id.to_owned());
    }
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok().filter(|h| !h.is_empty()))
        .ok_or_else(|| format!("id {id:?}: no host name to put in place of {{hostname}}"))?;
    Ok(id.replace("{hostname}", &host))
}

struct Text {
    who: Identity,
    ansi: bool,
}

impl<S, N> FormatEvent<S, N> for Text
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(&self, ctx: &FmtContext<'_, S, N>, mut w: Writer<'_>, event: &Event<'_>) -> fmt::Result {
        let meta = event.metadata();
        SystemTime.format_time(&mut w)?;
        let level = meta.level();
        if self.ansi {
            let colour = match *level {
                tracing::Level::ERROR => "31",
                tracing::Level::WARN => "33",
                tracing::Level::INFO => "32",
                _ => "34",
            };
            write!(w, " \x1b[{colour}m{level:>5}\x1b[0m")?;
        } else {
            write!(w, " {level:>5}")?;
        }
        write!(w, " {} {} {}: ", self.who.role, self.who.id, meta.target())?;
        ctx.field_format().format_fields(w.by_ref(), event)?;
        writeln!(w)
    }
}

struct Json {
    who: Identity,
}

#[derive(Default)]
struct JsonFields {
    message: Option<String>,
    fields: serde_json::Map<String, serde_json::Value>,
}

impl Visit for JsonFields {
    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        self.put(field, serde_json::Value::String(format!("{value:?}")));
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        self.put(field, value.into());
    }
    fn record_i64(&mut self, field: &Field, value: i64) {
        self.put(field, value.into());
    }
    fn record_u64(&mut self, field: &Field, value: u64) {
        self.put(field, value.into());
    }
    fn record_f64(&mut self, field: &Field, value: f64) {
        self.put(field, serde_json::Number::from_f64(value).map_or_else(|| value.to_string().into(), Into::into));
    }
    fn record_bool(&mut self, field: &Field, value: bool) {
        self.put(field, value.into());
    }
}

impl JsonFields {
    fn put(&mut self, field: &Field, value: serde_json::Value) {
        if field.name() == "message" {
            self.message = Some(match value {
                serde_json::Value::String(s) => s,
                v => v.to_string(),
            });
        } else {
            self.fields.insert(field.name().to_owned(), value);
        }
    }
}

impl<S, N> FormatEvent<S, N> for Json
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(&self, _: &FmtContext<'_, S, N>, mut w: Writer<'_>, event: &Event<'_>) -> fmt::Result {
        let meta = event.metadata();
        let mut time = String::new();
        SystemTime.format_time(&mut Writer::new(&mut time))?;
        let mut f = JsonFields::default();
        event.record(&mut f);
        let line = serde_json::json!({
            "timestamp": time,
            "level": meta.level().as_str(),
            "role": self.who.role,
            "id": self.who.id,
            "target": meta.target(),
            "message": f.message.unwrap_or_default(),
            "fields": f.fields,
        });
        writeln!(w, "{line}")
    }
}

/// Installs the global subscriber: `filter` in env-filter syntax, lines in `format`, `who` on each.
pub fn init(filter: &str, format: LogFormat, who: Identity) -> Result<(), String> {
    let filter = EnvFilter::try_new(filter).map_err(|e| format!("--log {filter:?}: {e}"))?;
    let ansi = format == LogFormat::Text
        && std::io::IsTerminal::is_terminal(&std::io::stderr())
        && std::env::var_os("NO_COLOR").is_none();
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi);
    let r = match format {
        LogFormat::Text => builder.event_format(Text { who, ansi }).try_init(),
        LogFormat::Json => builder.event_format(Json { who }).try_init(),
    };
    r.map_err(|e| format!("installing the log subscriber: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);

    impl std::io::Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn capture(format: LogFormat) -> String {
        let buf = Buf::default();
        let b = buf.clone();
        let who = Identity { role: "actor".into(), id: "actor-7".into() };
        let builder = tracing_subscriber::fmt().with_writer(move || b.clone()).with_ansi(false);
        let dispatch: tracing::Dispatch = match format {
            LogFormat::Text => builder.event_format(Text { who, ansi: false }).into(),
            LogFormat::Json => builder.event_format(Json { who }).into(),
        };
        tracing::dispatcher::with_default(&dispatch, || tracing::info!(decisions = 5u64, rate = 1.5, "driving"));
        String::from_utf8(buf.0.lock().unwrap().clone()).unwrap()
    }

    #[test]
    fn every_line_names_role_and_id() {
        let text = capture(LogFormat::Text);
        assert!(
            text.contains("  INFO actor actor-7 genepi_run::logging::tests: driving decisions=5 rate=1.5"),
            "{text}"
        );
        let json: serde_json::Value = serde_json::from_str(capture(LogFormat::Json).trim()).unwrap();
        assert_eq!(json["role"], "actor");
        assert_eq!(json["id"], "actor-7");
        assert_eq!(json["level"], "INFO");
        assert_eq!(json["message"], "driving");
        assert_eq!(json["fields"]["decisions"], 5);
        assert_eq!(json["fields"]["rate"], 1.5);
        assert!(json["timestamp"].as_str().unwrap().ends_with('Z'));
    }

    #[test]
    fn formats_parse_by_name() {
        assert_eq!("json".parse::<LogFormat>().unwrap(), LogFormat::Json);
        assert_eq!(LogFormat::Text.to_string().parse::<LogFormat>().unwrap(), LogFormat::Text);
        assert!("yaml".parse::<LogFormat>().unwrap_err().contains("expected text or json"));
    }

    #[test]
    fn hostname_is_expanded() {
        assert_eq!(expand_id("actor-1").unwrap(), "actor-1");
        let id = expand_id("actor-{hostname}").unwrap();
        assert!(id.starts_with("actor-") && !id.contains('{') && id.len() > "actor-".len(), "{id}");
    }
}
