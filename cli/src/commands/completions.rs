//! `genepi completions SHELL`: the shell completion script of every command and flag, on stdout.

/// Flags of `genepi completions`.
#[derive(clap::Args, Debug, Clone)]
pub struct CompletionsArgs {
    /// The shell: bash, zsh, fish, elvish or powershell (e.g. `genepi completions bash >
    /// ~/.local/share/bash-completion/completions/genepi`).
    pub shell: clap_complete::Shell,
}

/// Writes the completion script of `command` (the whole command line) for `args.shell` to `out`.
pub fn write(args: &CompletionsArgs, command: &mut clap::Command, out: &mut dyn std::io::Write) {
    clap_complete::generate(args.shell, command, "genepi", out);
}

/// Runs `genepi completions` for `command`, the whole command line.
pub fn run(args: &CompletionsArgs, command: &mut clap::Command) -> anyhow::Result<()> {
    write(args, command, &mut std::io::stdout().lock());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::Cli;
    use clap::CommandFactory;

    #[test]
    fn every_shell_gets_a_script_naming_the_subcommands_and_their_flags() {
        for shell in [clap_complete::Shell::Bash, clap_complete::Shell::Zsh, clap_complete::Shell::Fish] {
            let mut out = Vec::new();
            write(&CompletionsArgs { shell }, &mut Cli::command(), &mut out);
            let text = String::from_utf8(out).unwrap();
            for word in ["genepi", "train", "launch", "serve", "stop-on-convergence", "metrics-listen"] {
                assert!(text.contains(word), "{shell:?} completions lack {word}");
            }
        }
        let e = <Cli as clap::Parser>::try_parse_from(["genepi", "completions", "tcsh"]).unwrap_err();
        assert!(e.to_string().contains("tcsh"), "{e}");
    }
}
