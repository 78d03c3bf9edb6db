//! JUnit XML reports, so that CI systems show `bronchosim run` and `bronchosim bench` results
//! as test cases: one case per scenario (or per scenario and metric), a missed bound one
//! failure naming the case and the metric.
//!
//! The output is deterministic (no timestamps or host names; cases and properties in the order
//! given) and always well-formed XML 1.0: `& < > " '` are escaped, and characters XML 1.0
//! cannot carry at all (control characters other than tab, line feed and carriage return, and
//! U+FFFE / U+FFFF) are written as the visible text `\u{…}`.
//!
//! ```
//! use bronchosim_scenarios::junit::{JunitCase, JunitFailure, JunitReport};
//!
//! let mut case = JunitCase::new("worst-case", "bronchosim.run", 12.5);
//! case.failures.push(JunitFailure {
//!     message: "worst-case: sr5 = 0.41 < sr5_min = 0.5".to_owned(),
//!     detail: "SR@5mm 0.41 is below the scenario's bound 0.5".to_owned(),
//! });
//! let report = JunitReport {
//!     name: "bronchosim run".to_owned(),
//!     cases: vec![JunitCase::new("quickstart", "bronchosim.run", 3.25), case],
//! };
//! let xml = report.to_xml();
//! assert!(xml.contains(r#"<testsuite name="bronchosim run" tests="2" failures="1""#));
//! assert!(xml.contains(r#"<failure message="worst-case: sr5 = 0.41 &lt; sr5_min = 0.5""#));
//! ```

use std::fmt::Write as _;
use std::path::Path;

/// A JUnit report: one `<testsuite>` (inside `<testsuites>`) of test cases.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JunitReport {
    /// The suite's name (`bronchosim run`, `bronchosim bench`).
    pub name: String,
    /// The test cases, in the order they are written.
    pub cases: Vec<JunitCase>,
}

/// One test case: passed when it has no failures.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JunitCase {
    /// The case's name (a scenario name, or `scenario/metric`).
    pub name: String,
    /// The group CI tools sort cases under (`bronchosim.run`, `bronchosim.bench.<suite>`).
    pub classname: String,
    /// How long the case took, seconds; negative or non-finite times are written as 0.
    pub time_s: f64,
    /// Why the case failed, one entry per missed check; empty when it passed.
    pub failures: Vec<JunitFailure>,
    /// Name-value pairs shown with the case (seed, metrics), in the order given; optional.
    pub properties: Vec<(String, String)>,
}

/// One failed check of a case.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct JunitFailure {
    /// A one-line summary (the `message` attribute): which case, which metric, which bound.
    pub message: String,
    /// The longer explanation, written as the element's text; may be empty.
    pub detail: String,
}

impl JunitCase {
    /// A passing case with no properties.
    pub fn new(name: impl Into<String>, classname: impl Into<String>, time_s: f64) -> Self {
        Self {
            name: name.into(),
            classname: classname.into(),
            time_s,
            failures: Vec::new(),
            properties: Vec::new(),
        }
    }

    /// Whether the case has at least one failure.
    pub fn failed(&self) -> bool {
        !self.failures.is_empty()
    }
}

impl JunitReport {
    /// Number of test cases (the `tests` attribute).
    pub fn tests(&self) -> usize {
        self.cases.len()
    }

    /// Number of failed test cases (the `failures` attribute): a case with several failures
    /// counts once, as JUnit counts failed tests, not failed assertions.
    pub fn failures(&self) -> usize {
        self.cases.iter().filter(|c| c.failed()).count()
    }

    /// Total time of the cases, seconds, as written (each case's time clamped as in
    /// [`JunitCase::time_s`]).
    pub fn time_s(&self) -> f64 {
        self.cases.iter().map(|c| written_time_s(c.time_s)).sum()
    }

    /// The report as a JUnit XML document (UTF-8, ending with a line feed).
    pub fn to_xml(&self) -> String {
        let mut xml = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
        let counts = format!(
            "tests=\"{}\" failures=\"{}\" errors=\"0\"",
            self.tests(),
            self.failures()
        );
        let time = format_time(self.time_s());
        let name = escape(&self.name, Context::Attribute);
        // `write!` into a String cannot fail; the results are ignored for that reason.
        let _ = writeln!(xml, "<testsuites name=\"{name}\" {counts} time=\"{time}\">");
        let _ = writeln!(
            xml,
            "  <testsuite name=\"{name}\" {counts} skipped=\"0\" time=\"{time}\">"
        );
        for case in &self.cases {
            write_case(&mut xml, case);
        }
        xml.push_str("  </testsuite>\n</testsuites>\n");
        xml
    }

    /// Writes [`JunitReport::to_xml`] to `path` atomically (a temporary file renamed into
    /// place, see [`bronchosim::dataset::write_atomic`]), creating the parent folder.
    pub fn write(&self, path: impl AsRef<Path>) -> std::io::Result<()> {
        bronchosim::dataset::write_atomic(path.as_ref(), self.to_xml().as_bytes()).map_err(|e| {
            let kind = match &e {
                bronchosim::dataset::DatasetError::Io { source, .. } => source.kind(),
                _ => std::io::ErrorKind::Other,
            };
            std::io::Error::new(kind, e.to_string())
        })
    }
}

/// Appends one `<testcase>` element.
fn write_case(xml: &mut String, case: &JunitCase) {
    let _ = write!(
        xml,
        "    <testcase name=\"{}\" classname=\"{}\" time=\"{}\"",
        escape(&case.name, Context::Attribute),
        escape(&case.classname, Context::Attribute),
        format_time(written_time_s(case.time_s)),
    );
    if case.properties.is_empty() && case.failures.is_empty() {
        xml.push_str("/>\n");
        return;
    }
    xml.push_str(">\n");
    if !case.properties.is_empty() {
        xml.push_str("      <properties>\n");
        for (name, value) in &case.properties {
            let _ = writeln!(
                xml,
                "        <property name=\"{}\" value=\"{}\"/>",
                escape(name, Context::Attribute),
                escape(value, Context::Attribute),
            );
        }
        xml.push_str("      </properties>\n");
    }
    for failure in &case.failures {
        let _ = write!(
            xml,
            "      <failure message=\"{}\" type=\"failure\"",
            escape(&failure.message, Context::Attribute)
        );
        if failure.detail.is_empty() {
            xml.push_str("/>\n");
        } else {
            let _ = writeln!(xml, ">{}</failure>", escape(&failure.detail, Context::Text));
        }
    }
    xml.push_str("    </testcase>\n");
}

/// A case's time as it is written: negative and non-finite times become 0.
fn written_time_s(time_s: f64) -> f64 {
    if time_s.is_finite() && time_s > 0.0 {
        time_s
    } else {
        0.0
    }
}

/// Seconds with millisecond resolution, as JUnit readers expect (`12.345`).
fn format_time(time_s: f64) -> String {
    format!("{time_s:.3}")
}

/// Where escaped text goes: attribute values must also keep their tabs and line breaks, which
/// XML parsers would otherwise turn into spaces.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Context {
    /// An attribute value in double quotes.
    Attribute,
    /// Element text.
    Text,
}

/// `text` escaped for `context`: markup characters as entities, characters XML 1.0 cannot
/// carry as visible `\u{…}` text.
fn escape(text: &str, context: Context) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            // A parser turns a raw CR (or CR LF) into LF everywhere, and tab and LF into spaces
            // inside attributes: character references keep them.
            '\r' => out.push_str("&#13;"),
            '\t' | '\n' if context == Context::Attribute => {
                let _ = write!(out, "&#{};", u32::from(c));
            }
            '\t' | '\n' => out.push(c),
            c if is_xml_char(c) => out.push(c),
            c => {
                let _ = write!(out, "\\u{{{:04x}}}", u32::from(c));
            }
        }
    }
    out
}

/// Whether XML 1.0 allows `c` in a document at all (the `Char` production, less the
/// characters handled by [`escape`] itself).
fn is_xml_char(c: char) -> bool {
    matches!(c, '\u{20}'..='\u{D7FF}' | '\u{E000}'..='\u{FFFD}' | '\u{10000}'..)
}

#[cfg(test)]
mod tests {
    use quick_xml::events::Event;

    use super::*;

    /// One element of a parsed document: name, attributes (unescaped) and text (unescaped).
    #[derive(Debug, Default)]
    struct Element {
        name: String,
        attributes: Vec<(String, String)>,
        text: String,
        children: Vec<Element>,
    }

    impl Element {
        fn attr(&self, name: &str) -> &str {
            self.attributes
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, v)| v.as_str())
                .unwrap_or_else(|| panic!("<{}> has no `{name}`", self.name))
        }

        fn children(&self, name: &str) -> Vec<&Element> {
            self.children.iter().filter(|c| c.name == name).collect()
        }
    }

    fn element(start: &quick_xml::events::BytesStart<'_>) -> Element {
        let attributes = start
            .attributes()
            .map(|a| {
                let a = a.expect("well-formed attribute");
                let name = String::from_utf8(a.key.as_ref().to_vec()).expect("UTF-8 name");
                let value = a.unescape_value().expect("known entities").into_owned();
                (name, value)
            })
            .collect();
        Element {
            name: String::from_utf8(start.name().as_ref().to_vec()).expect("UTF-8 name"),
            attributes,
            ..Element::default()
        }
    }

    /// Parses `xml` strictly (matching end tags, one root, every character allowed by XML
    /// 1.0, only the five predefined entities) and returns the root element.
    fn parse(xml: &str) -> Element {
        for c in xml.chars() {
            assert!(
                is_xml_char(c) || matches!(c, '\t' | '\n'),
                "{c:?} is not allowed in XML 1.0"
            );
        }
        assert!(xml.starts_with("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"));
        let mut reader = quick_xml::Reader::from_str(xml);
        let mut stack: Vec<Element> = Vec::new();
        let mut root = None;
        loop {
            match reader.read_event().expect("well-formed XML") {
                Event::Decl(_) => {}
                Event::Start(start) => stack.push(element(&start)),
                Event::Empty(start) => {
                    let done = element(&start);
                    match stack.last_mut() {
                        Some(parent) => parent.children.push(done),
                        None => panic!("an empty root element"),
                    }
                }
                Event::End(_) => {
                    let done = stack.pop().expect("an open element");
                    match stack.last_mut() {
                        Some(parent) => parent.children.push(done),
                        None => {
                            assert!(root.is_none(), "two root elements");
                            root = Some(done);
                        }
                    }
                }
                Event::Text(text) => {
                    let text = text.decode().expect("UTF-8 text");
                    match stack.last_mut() {
                        Some(open) => open.text.push_str(&text),
                        None => assert!(text.trim().is_empty(), "text outside the root"),
                    }
                }
                Event::GeneralRef(reference) => {
                    let c = match reference.resolve_char_ref().expect("a valid reference") {
                        Some(c) => c,
                        None => match reference.decode().expect("UTF-8").as_ref() {
                            "amp" => '&',
                            "lt" => '<',
                            "gt" => '>',
                            "quot" => '"',
                            "apos" => '\'',
                            other => panic!("unknown entity &{other};"),
                        },
                    };
                    stack.last_mut().expect("inside an element").text.push(c);
                }
                Event::Eof => break,
                other => panic!("unexpected {other:?}"),
            }
        }
        assert!(stack.is_empty(), "unclosed elements");
        root.expect("a root element")
    }

    fn sample() -> JunitReport {
        let mut slow = JunitCase::new("worst-case", "bronchosim.run", 12.3456);
        slow.properties = vec![
            ("seed".to_owned(), "4".to_owned()),
            ("ate_mm".to_owned(), "3.2".to_owned()),
        ];
        slow.failures = vec![
            JunitFailure {
                message: "worst-case: sr5 = 0.41 < sr5_min = 0.5".to_owned(),
                detail: "SR@5mm below its bound".to_owned(),
            },
            JunitFailure {
                message: "worst-case: ate_mm = 3.2 > ate_max_mm = 3".to_owned(),
                detail: String::new(),
            },
        ];
        JunitReport {
            name: "bronchosim run".to_owned(),
            cases: vec![
                JunitCase::new("quickstart", "bronchosim.run", 1.5),
                slow,
                JunitCase::new("fisheye", "bronchosim.run", 0.25),
            ],
        }
    }

    #[test]
    fn counts_and_times_are_written() {
        let report = sample();
        assert_eq!((report.tests(), report.failures()), (3, 1));
        let root = parse(&report.to_xml());
        assert_eq!(root.name, "testsuites");
        let suites = root.children("testsuite");
        assert_eq!(suites.len(), 1);
        for el in [&root, suites[0]] {
            assert_eq!(el.attr("name"), "bronchosim run");
            assert_eq!(el.attr("tests"), "3");
            assert_eq!(
                el.attr("failures"),
                "1",
                "a case with two failures counts once"
            );
            assert_eq!(el.attr("errors"), "0");
            assert_eq!(el.attr("time"), "14.096");
        }
        let cases = suites[0].children("testcase");
        let names: Vec<&str> = cases.iter().map(|c| c.attr("name")).collect();
        assert_eq!(names, ["quickstart", "worst-case", "fisheye"]);
        assert_eq!(cases[1].attr("time"), "12.346");
        assert_eq!(cases[1].attr("classname"), "bronchosim.run");
        assert!(cases[0].children.is_empty() && cases[2].children.is_empty());
        let properties = cases[1].children("properties");
        let pairs: Vec<(&str, &str)> = properties[0]
            .children("property")
            .iter()
            .map(|p| (p.attr("name"), p.attr("value")))
            .collect();
        assert_eq!(pairs, [("seed", "4"), ("ate_mm", "3.2")]);
    }

    #[test]
    fn failures_carry_message_and_detail() {
        let root = parse(&sample().to_xml());
        let case = &root.children("testsuite")[0].children("testcase")[1];
        let failures = case.children("failure");
        assert_eq!(failures.len(), 2);
        assert_eq!(
            failures[0].attr("message"),
            "worst-case: sr5 = 0.41 < sr5_min = 0.5"
        );
        assert_eq!(failures[0].text, "SR@5mm below its bound");
        assert_eq!(
            failures[1].attr("message"),
            "worst-case: ate_mm = 3.2 > ate_max_mm = 3"
        );
        assert_eq!(failures[1].text, "");
        // Properties come before failures, as the JUnit schema orders them.
        assert_eq!(case.children[0].name, "properties");
    }

    #[test]
    fn markup_and_control_characters_are_escaped() {
        let hostile = "a&b<c>d\"e'f\tg\nh\ri\u{0}j\u{1b}k\u{7f}l\u{fffe}m\u{1F600}]]>";
        // What a reader gets back: markup characters, tab, line feed and carriage return
        // unchanged; the characters XML cannot carry as visible escapes.
        let expected = "a&b<c>d\"e'f\tg\nh\ri\\u{0000}j\\u{001b}k\u{7f}l\\u{fffe}m\u{1F600}]]>";
        let mut case = JunitCase::new(hostile, hostile, 1.0);
        case.properties
            .push((hostile.to_owned(), hostile.to_owned()));
        case.failures.push(JunitFailure {
            message: hostile.to_owned(),
            detail: hostile.to_owned(),
        });
        let report = JunitReport {
            name: hostile.to_owned(),
            cases: vec![case],
        };
        let xml = report.to_xml();
        assert!(xml.contains("a&amp;b&lt;c&gt;d&quot;e&apos;f&#9;g&#10;h&#13;i\\u{0000}"));
        let root = parse(&xml);
        assert_eq!(root.attr("name"), expected);
        let case = &root.children("testsuite")[0].children("testcase")[0];
        assert_eq!(case.attr("name"), expected);
        assert_eq!(case.attr("classname"), expected);
        let property = &case.children("properties")[0].children("property")[0];
        assert_eq!(
            (property.attr("name"), property.attr("value")),
            (expected, expected)
        );
        let failure = &case.children("failure")[0];
        assert_eq!(failure.attr("message"), expected);
        assert_eq!(failure.text, expected);
    }

    #[test]
    fn output_is_deterministic_and_times_are_sane() {
        let report = sample();
        assert_eq!(report.to_xml(), report.clone().to_xml());
        let odd = JunitReport {
            name: String::new(),
            cases: vec![
                JunitCase::new("nan", "c", f64::NAN),
                JunitCase::new("inf", "c", f64::INFINITY),
                JunitCase::new("neg", "c", -2.0),
                JunitCase::new("ok", "c", 0.0005),
            ],
        };
        let root = parse(&odd.to_xml());
        let times: Vec<&str> = root.children("testsuite")[0]
            .children("testcase")
            .iter()
            .map(|c| c.attr("time"))
            .collect();
        assert_eq!(times, ["0.000", "0.000", "0.000", "0.001"]);
        assert_eq!(root.attr("time"), "0.001");
        // An empty report is still a valid document.
        let empty = parse(&JunitReport::default().to_xml());
        assert_eq!(empty.attr("tests"), "0");
        assert_eq!(empty.children("testsuite")[0].children.len(), 0);
    }

    #[test]
    fn write_replaces_the_file_atomically() {
        let dir = std::env::temp_dir().join(format!("bronchosim-junit-{}", std::process::id()));
        let path = dir.join("reports/junit.xml");
        let report = sample();
        report.write(&path).expect("written");
        assert_eq!(
            std::fs::read_to_string(&path).expect("read"),
            report.to_xml()
        );
        let smaller = JunitReport {
            name: "again".to_owned(),
            cases: Vec::new(),
        };
        smaller.write(&path).expect("rewritten");
        assert_eq!(
            std::fs::read_to_string(&path).expect("read"),
            smaller.to_xml()
        );
        let names: Vec<_> = std::fs::read_dir(path.parent().expect("parent"))
            .expect("list")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(names, ["junit.xml"], "no temporary file is left behind");
        // A path under a file cannot be written: an error that names the path.
        let err = report.write(path.join("x.xml")).expect_err("under a file");
        assert!(err.to_string().contains("junit.xml"), "{err}");
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
