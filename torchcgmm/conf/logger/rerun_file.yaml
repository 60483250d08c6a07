# Write a Rerun recording into the run directory (open it with `rerun skill_transfer.rrd`).
kind: file
path: skill_transfer.rrd
