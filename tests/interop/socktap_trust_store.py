"""Gives Vanetza's socktap a TS 103 097 v1.3.1 (v3) trust store: with `--security certs`,
every `--trusted-certificate` (a root) goes into a v3::TrustStore and, with every
`--certificate-chain` member, into an IssuerMemoryLookup that the certificate validator walks.
Stock socktap wires `--trusted-certificate` for v2 only, so its v3 verifier anchors nothing and
accepts any chain ("fail open" in DefaultCertificateValidator::is_chain_anchored).

    python3 tests/interop/socktap_trust_store.py VANETZA_SRC/tools/socktap
"""
import pathlib
import sys

t = pathlib.Path(sys.argv[1]) / "security.cpp"
s = t.read_text()
if "v3_trust_store" in s:
    sys.exit(0)


def sub(old, new):
    global s
    if old not in s:
        sys.exit(f"socktap_trust_store.py: {t}: expected text not found: {old[:60]!r}")
    s = s.replace(old, new, 1)


sub("#include <vanetza/security/v3/certificate_validator.hpp>\n",
    "#include <vanetza/security/v3/certificate_validator.hpp>\n"
    "#include <vanetza/security/v3/issuer_memory_lookup.hpp>\n"
    "#include <vanetza/security/v3/trust_store.hpp>\n")
# The members, beside the validator that uses them.
sub("    security::v3::DefaultCertificateValidator cert_validator;\n",
    "    security::v3::DefaultCertificateValidator cert_validator;\n"
    "    security::v3::TrustStore v3_trust_store;\n"
    "    security::v3::IssuerMemoryLookup v3_issuers;\n")
# Filled where the v3 context gets its certificates.
sub("                context->cert_provider = load_v3_certificates(cert_path, cert_key_path, chain_paths);\n",
    "                context->cert_provider = load_v3_certificates(cert_path, cert_key_path, chain_paths);\n"
    "                if (vm.count(\"trusted-certificate\")) {\n"
    "                    for (auto& p : vm[\"trusted-certificate\"].as<std::vector<std::string> >()) {\n"
    "                        auto root = security::v3::load_certificate_from_file(p);\n"
    "                        context->v3_trust_store.insert(root);\n"
    "                        context->v3_issuers.insert(root);\n"
    "                    }\n"
    "                    for (auto& p : chain_paths) {\n"
    "                        context->v3_issuers.insert(security::v3::load_certificate_from_file(p));\n"
    "                    }\n"
    "                    context->cert_validator.use_trust_store(&context->v3_trust_store);\n"
    "                    context->cert_validator.use_issuer_lookup(&context->v3_issuers);\n"
    "                    std::cerr << \"socktap: v3 trust store with \" << vm[\"trusted-certificate\"].as<std::vector<std::string> >().size() << \" root(s)\" << std::endl;\n"
    "                }\n")
if "#include <iostream>" not in s:
    s = s.replace("#include <stdexcept>\n", "#include <stdexcept>\n#include <iostream>\n", 1)
t.write_text(s)
