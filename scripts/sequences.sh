# The benchmark sequences that the ego-motion and MOS benchmarks share (sourced by
# ego_benchmark.sh and mos_benchmark.sh): two hard road sequences and one hard water
# sequence used nowhere else in the project, 800 frames each, 50-frame split blocks
# assigned stratified, so that validation sees every category.
#   make_sequences BIN OUT   writes OUT/data/{road-a,road-b,water} where absent
make_sequences() {
  local bin=$1 out=$2 name preset seed
  declare -A seq=([road-a]="road 4242" [road-b]="road 5151" [water]="water 6161")
  mkdir -p "$out/data"
  for name in road-a road-b water; do
    read -r preset seed <<<"${seq[$name]}"
    [ -d "$out/data/$name" ] || "$bin" synth --out "$out/data/$name" --preset "$preset" --difficulty hard \
      --frames 800 --seed "$seed" --set block_frames=50 --set split_assignment=stratified >&2
  done
}
