# @package _global_
# Thesis Ch. 5 (online_learning recipe): the glyphs and sensory sets, every fuzziness of Tables 5.1-5.3.
n_components: 4
fuzziness: [null, 1.2, 2.0, 4.0]
record_every: 10
