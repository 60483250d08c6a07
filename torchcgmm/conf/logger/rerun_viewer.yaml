# Stream to a Rerun viewer started for the run and keep the file too (without a display: the file only).
kind: viewer
path: skill_transfer.rrd
