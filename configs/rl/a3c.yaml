# Plain A3C (no meta-SGD).
meta: false
