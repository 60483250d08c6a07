kind: none
path: null
