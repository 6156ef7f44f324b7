#!/usr/bin/env bash
# Builds PaPRL's container image from this checkout: the ordinary release binaries (the very
# files `cargo build --release` and the test suite use, so no second build of the stack is
# needed) with the shared libraries they load (glibc's loader, libc, libm, libgcc_s: what `ldd`
# lists), staged with a passwd file into a context for deploy/Dockerfile, then `docker build`.
# Prints the image's size.
#
#   deploy/build-images.sh [TAG]        (default tag: paprl:local)
#
# The libraries are the build machine's own, copied at their paths, so the binaries run in the
# image exactly as they ran here; nothing is pulled from an image registry.
set -euo pipefail
cd "$(dirname "$0")/.."
tag="${1:-paprl:local}"
echo "building release binaries (reuses target/release) …"
cargo build --release --locked -p paprl -p paprl-env -p paprl-agent -p paprl-registry
out="target/release"
ctx="target/docker-context"
rm -rf "$ctx"
# The volumes mount under /data; empty folders owned by the user make Docker initialise a new
# named volume with that owner (a missing mount point would be created as root).
mkdir -p "$ctx/bin" "$ctx/etc" "$ctx/data/registry" "$ctx/data/state" "$ctx/lib" "$ctx/lib64"
for b in paprl paprl-env paprl-agent paprl-registry; do
    # The image carries no debugger: strip the debug info the release profile keeps.
    objcopy --strip-debug "$out/$b" "$ctx/bin/$b" 2>/dev/null || cp "$out/$b" "$ctx/bin/$b"
    # Every library the binary loads, at the path it is loaded from (the loader's path is the
    # first word of its line; the others follow "=>"; the vDSO has no file).
    ldd "$out/$b" | awk '/=>/ { if ($3 ~ /^\//) print $3; next } $1 ~ /^\// { print $1 }' > "$ctx/libs.txt"
    while read -r lib; do
        mkdir -p "$ctx$(dirname "$lib")"
        cp -L "$lib" "$ctx$lib"
    done < "$ctx/libs.txt"
done
rm -f "$ctx/libs.txt"
# CA certificates for the registry's S3 client over https (rustls reads SSL_CERT_FILE): the
# build machine's bundle, or an empty one (a plain-http endpoint still works) with a warning.
mkdir -p "$ctx/etc/ssl/certs"
if [ -r /etc/ssl/certs/ca-certificates.crt ]; then
    cp /etc/ssl/certs/ca-certificates.crt "$ctx/etc/ssl/certs/"
else
    echo "warning: /etc/ssl/certs/ca-certificates.crt not found; the image trusts no CA (S3 over https will fail)" >&2
    : > "$ctx/etc/ssl/certs/ca-certificates.crt"
fi
printf 'root:x:0:0:root:/:/sbin/nologin\npaprl:x:10001:10001:paprl:/data:/sbin/nologin\n' > "$ctx/etc/passwd"
printf 'root:x:0:\npaprl:x:10001:\n' > "$ctx/etc/group"
cp deploy/Dockerfile "$ctx/Dockerfile"
docker build --quiet -t "$tag" "$ctx" > /dev/null
size="$(docker image inspect "$tag" --format '{{.Size}}')"
echo "built $tag: $((size / 1024 / 1024)) MiB ($(ls "$ctx/bin" | tr '\n' ' '))"
