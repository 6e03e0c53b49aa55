//! The docs a user reads: every relative link in README.md and docs/ resolves (the file,
//! and the heading where the link names one); every `radarmoseve …` command line they
//! show parses (`cli::check`: the subcommand, its flags, and every override's key); every
//! config file in configs/ loads; and the config reference is what the config types
//! generate. Each check is also shown to fail on a broken link, an unknown flag and an
//! unknown key.

use radarmoseve::config::Config;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// README.md and every page under docs/.
fn pages() -> Vec<PathBuf> {
    let mut out = vec![root().join("README.md")];
    let mut dirs = vec![root().join("docs")];
    while let Some(dir) = dirs.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "md") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// GitHub's anchor of a heading: lower case, punctuation but `-` and `_` dropped, spaces
/// as `-`.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || matches!(c, ' ' | '-' | '_'))
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

/// The text of a page outside fenced code blocks, which hold no links.
fn prose(text: &str) -> String {
    let mut out = String::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

fn anchors(text: &str) -> Vec<String> {
    prose(text).lines().filter_map(|l| l.strip_prefix('#')).map(|h| slug(h.trim_start_matches('#'))).collect()
}

/// Every `[text](target)` link's target.
fn links(text: &str) -> Vec<String> {
    let text = prose(text);
    let mut out = Vec::new();
    let mut rest = text.as_str();
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        if let Some(end) = rest.find(')') {
            out.push(rest[..end].to_string());
        }
    }
    out
}

/// What is wrong with each relative link of `page` (`text` its contents).
fn broken_links(page: &Path, text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for target in links(text) {
        if target.contains("://") || target.starts_with("mailto:") {
            continue;
        }
        let (file, anchor) = target.split_once('#').map_or((target.as_str(), None), |(f, a)| (f, Some(a)));
        let path = if file.is_empty() { page.to_path_buf() } else { page.parent().unwrap().join(file) };
        if !path.exists() {
            out.push(format!("{}: `{target}`: no {}", page.display(), path.display()));
            continue;
        }
        if let (Some(anchor), true) = (anchor, path.extension().is_some_and(|x| x == "md")) {
            if !anchors(&std::fs::read_to_string(&path).unwrap()).iter().any(|a| a == anchor) {
                out.push(format!("{}: `{target}`: no heading #{anchor} in {}", page.display(), path.display()));
            }
        }
    }
    out
}

/// A shell line's words: quotes removed, a trailing comment and anything after a pipe,
/// `&&`, `;` or a redirection left out.
fn words(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let (mut word, mut quote, mut any) = (String::new(), None, false);
    for c in line.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => word.push(c),
            (None, '"' | '\'') => {
                quote = Some(c);
                any = true;
            }
            (None, c) if c.is_whitespace() => {
                if any || !word.is_empty() {
                    out.push(std::mem::take(&mut word));
                }
                any = false;
            }
            (None, c) => word.push(c),
        }
    }
    if any || !word.is_empty() {
        out.push(word);
    }
    let end = out.iter().position(|w| w.starts_with('#') || matches!(w.as_str(), "|" | "&&" | ";" | ">" | "2>&1"));
    out.truncate(end.unwrap_or(out.len()));
    out
}

/// Every command line a page shows, and whether it is whole: the lines of its fenced
/// blocks that run `radarmoseve` (continuations joined), and its inline code spans that
/// do (in a sentence, they may leave required arguments out), where they are a command
/// and not a synopsis (`[optional]`, `a|b`, `…`, `<placeholder>`).
fn commands(text: &str) -> Vec<(String, bool)> {
    let runs = |l: &str| {
        let l = l.trim_start().trim_start_matches("$ ");
        ["radarmoseve ", "target/release/radarmoseve "].iter().find_map(|p| l.strip_prefix(p)).map(str::to_string)
    };
    let mut out = Vec::new();
    let mut fenced = false;
    let mut pending: Option<String> = None;
    // A paragraph's lines joined, so that a code span wrapped over two lines is one.
    let mut paragraph = String::new();
    let spans = |paragraph: &mut String, out: &mut Vec<(String, bool)>| {
        for (k, span) in paragraph.split('`').enumerate() {
            let synopsis = span.contains(['[', '|', '…', '<']);
            if let (1, Some(c), false) = (k % 2, runs(span), synopsis) {
                out.push((c, false));
            }
        }
        paragraph.clear();
    };
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            spans(&mut paragraph, &mut out);
            fenced = !fenced;
            continue;
        }
        if fenced {
            let joined = match pending.take() {
                Some(p) => Some(format!("{p} {}", line.trim())),
                None => runs(line),
            };
            if let Some(j) = joined {
                match j.strip_suffix('\\') {
                    Some(head) => pending = Some(head.to_string()),
                    None => out.push((j, true)),
                }
            }
            continue;
        }
        if line.trim().is_empty() || line.starts_with('|') {
            spans(&mut paragraph, &mut out);
        }
        paragraph.push_str(line.trim());
        paragraph.push(' ');
    }
    spans(&mut paragraph, &mut out);
    out
}

/// Why a shown command line does not parse, or none.
fn bad_command(line: &str, whole: bool) -> Option<String> {
    let mut args = vec!["radarmoseve".to_string()];
    args.extend(words(line));
    radarmoseve::cli::check(&args, whole).err().map(|e| format!("`radarmoseve {line}`: {e:#}"))
}

#[test]
fn every_relative_link_resolves() {
    let broken: Vec<String> =
        pages().iter().flat_map(|p| broken_links(p, &std::fs::read_to_string(p).unwrap())).collect();
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
    // And the check sees a broken one, of either kind.
    let page = root().join("README.md");
    let bad =
        broken_links(&page, "[a](docs/no-such-page.md) [b](docs/commands.md#no-such-heading) [c](docs/commands.md)");
    assert_eq!(bad.len(), 2, "{bad:?}");
    eprintln!("a broken link, as the test reports it: {}", bad[0]);
}

#[test]
fn every_command_line_shown_parses_with_real_flags_and_keys() {
    let mut shown = 0;
    let mut bad = Vec::new();
    for page in pages() {
        for (line, whole) in commands(&std::fs::read_to_string(&page).unwrap()) {
            shown += 1;
            bad.extend(bad_command(&line, whole).map(|e| format!("{}: {e}", page.display())));
        }
    }
    assert!(bad.is_empty(), "{} of {shown} command lines do not parse:\n{}", bad.len(), bad.join("\n"));
    assert!(shown >= 20, "only {shown} command lines found: the extraction is broken");
    // And the check refuses an unknown flag and an unknown key, and takes a good line.
    let flag = bad_command("evaluate --run checkpoints/demo --no-such-flag", true).expect("an unknown flag");
    let key = bad_command("pipeline --config configs/demo.yaml model.no_such_key=3", true).expect("an unknown key");
    assert!(key.contains("model.no_such_key is not a config key"), "{key}");
    assert_eq!(bad_command("pipeline --config configs/demo.yaml \"data_path=$DATA\" eve.epoch=4", true), None);
    assert_eq!(
        bad_command("synth --out d --preset road --set block_frames=50", true),
        None,
        "synth's --set is not a key"
    );
    assert!(bad_command("evaluate", true).is_some(), "a whole line needs its required arguments");
    assert_eq!(bad_command("evaluate", false), None, "a command named in a sentence need not");
    eprintln!("an unknown flag, as the test reports it: {flag}\nan unknown key: {key}");
}

#[test]
fn every_config_file_loads() {
    let mut n = 0;
    for e in std::fs::read_dir(root().join("configs")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "yaml") {
            Config::load(Some(&p), &[]).unwrap_or_else(|e| panic!("{}: {e:#}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 5, "{n} configs");
}

#[test]
fn the_config_reference_is_what_the_config_types_generate() {
    let page = root().join("docs/config-reference.md");
    let committed = std::fs::read_to_string(&page).unwrap_or_default();
    let generated = radarmoseve::config::reference::markdown();
    assert!(
        committed == generated,
        "{} differs from the config types: regenerate it with `target/release/radarmoseve config --reference > docs/config-reference.md`",
        page.display()
    );
    for key in Config::keys() {
        assert!(committed.contains(&format!("| `{key}` |")), "{key} is missing from {}", page.display());
    }
}
