#!/usr/bin/env bash
# Regenerate the fixture clips under fixtures/clips/ with the ffmpeg CLI.
#
# Deterministic: fixed encoder settings (one x264 thread, fixed GOP and B-frame pattern, no scene
# cut, bitexact muxing without metadata), so re-running gives byte-identical files with the same
# ffmpeg/x264 build (checked with sha256sum on Debian 12's ffmpeg 5.1).
#
#   textured.mp4  640x360, 30 frames, 30 fps, H.264 yuv420p with B-frames (I B B B P ...), rich
#                 texture (mandelbrot zoom + a moving testsrc2 inset); moov at the front
#   textured.mkv  the same H.264 stream remuxed into Matroska (no frame count in the container)
#   index.mp4     320x180, 40 frames, B-frames; each frame shows its own display index as 8 bits,
#                 LSB first, in 40x40 blocks (row 0: white = 1, row 1: the inverse); the rest is
#                 moving testsrc2 content. Read back with `video::decode_index_pattern`.
#   index.mkv     index.mp4 remuxed into Matroska
#   short10.mp4   the first 10 frames of the textured content
#   frames/       frame_1.png .. frame_20.png (not zero-padded, so natural sort matters), 320x180,
#                 the index pattern for indices 0..19, plus a non-image file that must be ignored
#   empty.mp4     0 bytes
#   text.mp4      a text file with a video extension
#   truncated.mp4 the first 40% of textured.mp4's bytes (the moov is complete, mdat is cut)
#
# Usage: scripts/make_clips.sh [OUT_DIR]   (default: fixtures/clips next to this script)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
out="${1:-$here/../fixtures/clips}"
mkdir -p "$out"
out="$(cd "$out" && pwd)"

command -v ffmpeg >/dev/null || { echo "make_clips.sh: ffmpeg not found (apt-get install ffmpeg)" >&2; exit 1; }

ff=(ffmpeg -nostdin -v error -y)
# Bit-exact muxing, no metadata, no creation time: same bytes on every run.
mux=(-fflags +bitexact -flags:v +bitexact -map_metadata -1)
# One thread (x264 output depends on threading), fixed GOP and B-frame pattern, no scene cut.
x264=(-c:v libx264 -threads 1 -preset medium -pix_fmt yuv420p -x264-params b-adapt=0:scenecut=0:open-gop=0)

textured_src="mandelbrot=s=640x360:rate=30:start_scale=0.3:end_scale=0.05:end_pts=200"
inset_src="testsrc2=s=200x120:rate=30"
textured_graph="[0:v][1:v]overlay=x='20+t*300':y='200-t*100':shortest=1,format=yuv420p"

# 8 bits of the frame number N, LSB first, one bit per 40 px column; luma 16 (0) / 235 (1).
bit='mod(floor(N/pow(2,floor(X/40))),2)'
index_graph="geq=lum='if(lt(Y,40),16+219*${bit},if(lt(Y,80),235-219*${bit},lum(X,Y)))':cb='if(lt(Y,40),128,cb(X,Y))':cr='if(lt(Y,40),128,cr(X,Y))'"
index_src="testsrc2=s=320x180:rate=30,format=yuv420p"

"${ff[@]}" -f lavfi -i "$textured_src" -f lavfi -i "$inset_src" -filter_complex "$textured_graph" \
    -frames:v 30 "${x264[@]}" -crf 26 -g 30 -bf 3 "${mux[@]}" -movflags +faststart "$out/textured.mp4"
"${ff[@]}" -i "$out/textured.mp4" -c copy "${mux[@]}" "$out/textured.mkv"

"${ff[@]}" -f lavfi -i "$index_src" -vf "$index_graph" \
    -frames:v 40 "${x264[@]}" -crf 26 -g 40 -bf 3 "${mux[@]}" -movflags +faststart "$out/index.mp4"
"${ff[@]}" -i "$out/index.mp4" -c copy "${mux[@]}" "$out/index.mkv"

"${ff[@]}" -f lavfi -i "$textured_src" -f lavfi -i "$inset_src" -filter_complex "$textured_graph" \
    -frames:v 10 "${x264[@]}" -crf 26 -g 10 -bf 2 "${mux[@]}" -movflags +faststart "$out/short10.mp4"

rm -rf "$out/frames"
mkdir -p "$out/frames"
"${ff[@]}" -f lavfi -i "$index_src" -vf "$index_graph,format=rgb24" -frames:v 20 \
    -start_number 1 "${mux[@]}" "$out/frames/frame_%d.png"
printf 'Not an image: read_window must ignore this file.\n' >"$out/frames/notes.txt"

: >"$out/empty.mp4"
printf 'This is a text file, not a video.\n' >"$out/text.mp4"
size=$(stat -c %s "$out/textured.mp4")
head -c $((size * 40 / 100)) "$out/textured.mp4" >"$out/truncated.mp4"

echo "fixtures written to $out" >&2
