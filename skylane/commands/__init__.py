"""One module per ``skylane`` subcommand, and the options several of them share."""
