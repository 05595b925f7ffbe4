# Plain A3C baseline: a 1x1 conv on the backbone features f_im.
names: []
