# Stream to a Rerun viewer started for the run (needs a display), and keep the file too.
kind: viewer
path: skill_transfer.rrd
