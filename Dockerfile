# proppant_wf: the README's install in a container (Debian 12 with Python 3.12).
FROM python:3.12-slim-bookworm
ENV DEBIAN_FRONTEND=noninteractive PWF_PYTHON=/usr/local/bin/python3.12 PWF_VENV=/opt/pwf \
    XDG_CACHE_HOME=/opt/pwf-cache
WORKDIR /opt/proppant_wf
COPY . .
RUN bash scripts/install.sh && rm -rf /var/lib/apt/lists/*
ENV PATH=/opt/pwf/bin:$PATH
CMD ["pwf", "doctor"]
