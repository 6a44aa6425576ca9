"""The Zenoh session of a process (`transport`: the one module of the fleet's processes that
imports zenoh), the access rules of a secure run (`access_rules`), its TLS files
(`tls_files`) and a process's part of the scenario, asked over Zenoh (`params`)."""
