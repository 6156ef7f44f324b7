#!/usr/bin/env bash
# Builds PaPRL's container image from this checkout: statically linked release binaries
# (glibc, `+crt-static`, so the image needs no libc), staged with a passwd file into a context
# for deploy/Dockerfile, then `docker build`. Prints the image's size.
#
#   deploy/build-images.sh [TAG]        (default tag: paprl:local)
#
# The static build has a target directory of its own (target/static/), so it neither invalidates
# nor waits on the lock of the ordinary target/ build: tests and this build can run side by side.
set -euo pipefail
cd "$(dirname "$0")/.."
tag="${1:-paprl:local}"
triple="$(rustc -vV | sed -n 's/^host: //p')"
echo "building static binaries for $triple …"
RUSTFLAGS="-C target-feature=+crt-static" cargo build --release --locked --target "$triple" --target-dir target/static \
    -p paprl -p paprl-env -p paprl-agent -p paprl-registry
out="target/static/$triple/release"
ctx="target/docker-context"
rm -rf "$ctx"
# The volumes mount under /data; empty folders owned by the user make Docker initialise a new
# named volume with that owner (a missing mount point would be created as root).
mkdir -p "$ctx/bin" "$ctx/etc" "$ctx/data/registry" "$ctx/data/state"
for b in paprl paprl-env paprl-agent paprl-registry; do
    # The image carries no debugger: strip the debug info the release profile keeps.
    objcopy --strip-debug "$out/$b" "$ctx/bin/$b" 2>/dev/null || cp "$out/$b" "$ctx/bin/$b"
    if ldd "$ctx/bin/$b" 2>&1 | grep "=>" > /dev/null; then
        echo "error: $b is dynamically linked; the image has no libc" >&2
        exit 1
    fi
done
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
