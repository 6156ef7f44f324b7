# PaPRL's one image: paprl, paprl-env, paprl-agent and paprl-registry with the few shared
# libraries they load (glibc's), on an empty base. Nothing is pulled (`FROM scratch`), so it builds on machines that cannot reach
# an image registry and, unchanged, on those that can. Build it with deploy/build-images.sh,
# which builds the release binaries and stages this folder's context:
#
#   context/bin/{paprl,paprl-env,paprl-agent,paprl-registry}
#   context/lib/…, context/lib64/…  (the libraries `ldd` lists, at their paths)
#   context/etc/{passwd,group}     (the non-root user 10001 "paprl")
#   context/etc/ssl/certs/ca-certificates.crt   (the build machine's CAs, for S3 over https)
#
# Each service picks its binary with `command:` (compose) or `command`/`args` (Kubernetes);
# every flag is also a PAPRL_* environment variable. Logs go to stdout/stderr.
FROM scratch
COPY etc/passwd etc/group /etc/
COPY etc/ssl/ /etc/ssl/
COPY lib/ /lib/
COPY lib64/ /lib64/
COPY bin/ /usr/local/bin/
ENV PATH=/usr/local/bin \
    SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt \
    PAPRL_LISTEN=0.0.0.0:50051
# Writable places for the user: the registry's store and agents' state live in volumes mounted
# here.
COPY --chown=10001:10001 data/ /data/
USER 10001:10001
WORKDIR /data
# The gRPC health protocol against this container's own server (PAPRL_LISTEN, 0.0.0.0 read as
# loopback), through the image's own binary: no shell or grpc_health_probe needed.
HEALTHCHECK --interval=5s --timeout=3s --start-period=5s --retries=3 CMD ["/usr/local/bin/paprl", "health"]
ENTRYPOINT []
CMD ["paprl", "--help"]
