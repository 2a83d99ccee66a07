# One image for every CausalNav service; compose picks the service with its command
# (`python -m services.<name>`). Build context: the repository root.
#
#   docker build -f compose/Dockerfile -t causalnav .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# Run-time Debian packages (the same list as SYSTEM_PACKAGES in the Makefile), and a C
# compiler: the controller compiles its NMPC's functions once (half the solve time; without
# one it runs them interpreted).
RUN apt-get update \
    && apt-get install -y --no-install-recommends libusb-1.0-0 gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /src
COPY pyproject.toml README.md ./
COPY shared/ shared/
COPY services/ services/
COPY bench/ bench/
# A regular (non-editable) install of the project, without the dev extras.
RUN pip install . && rm -rf /src

RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin causalnav \
    # the mount points of the named volumes, owned by the service user: an empty volume takes
    # its ownership from the image's directory (else it is root's, and the services cannot write)
    && mkdir -p /var/lib/causalnav /home/causalnav/.cache/causalnav \
    && chown -R causalnav /var/lib/causalnav /home/causalnav/.cache
USER causalnav
WORKDIR /home/causalnav

CMD ["causalnav", "--help"]
