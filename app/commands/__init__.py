"""One module per `probeless` command; each has `run(args) -> int` (the exit status), called by
app.cli with the parsed arguments."""
