"""Robot descriptions made up for the tests: small arms with every joint type, serial chains,
and malformed variants (one defect each)."""

INERTIAL = ('<inertial><mass value="{m}"/><origin xyz="{cx} 0 0"/><inertia ixx="{ixx}" '
            'iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial>')


def link(name, m=1.0, cx=0.25, ixx=0.001, iyy=0.02, izz=0.02):
    return f'<link name="{name}">' + INERTIAL.format(m=m, cx=cx, ixx=ixx, iyy=iyy, izz=izz) + \
        '</link>'


def joint(name, parent, child, jtype='revolute', axis='0 0 1', xyz='0 0 0', rpy='0 0 0',
          lower=-3.0, upper=3.0, effort=50.0, velocity=5.0, damping=0.1, extra=''):
    limit = '' if jtype in ('fixed', 'floating', 'planar') else \
        (f'<limit effort="{effort}" velocity="{velocity}"/>' if jtype == 'continuous' else
         f'<limit lower="{lower}" upper="{upper}" effort="{effort}" velocity="{velocity}"/>')
    return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
            f'{limit}<dynamics damping="{damping}"/>{extra}</joint>')


def robot(links, joints, name='test_arm'):
    return f'<robot name="{name}"><link name="base"/>' + ''.join(links) + ''.join(joints) + \
        '</robot>'


def two_joint_arm(type1='revolute', axis1='0 0 1', type2='revolute', axis2='0 1 0', **kw):
    """Two moving joints (and a fixed tool): planar-ish arm with a shoulder offset."""
    links = [link('l1', **kw.get('l1', {})), link('l2', **kw.get('l2', {})),
             link('tool', m=0.2, cx=0.0, ixx=1e-4, iyy=1e-4, izz=1e-4)]
    joints = [joint('j1', 'base', 'l1', type1, axis1, **kw.get('j1', {})),
              joint('j2', 'l1', 'l2', type2, axis2, xyz='0.5 0 0', **kw.get('j2', {})),
              joint('tool_joint', 'l2', 'tool', 'fixed', xyz='0.5 0 0')]
    return robot(links, joints)


def serial_chain(n: int) -> str:
    """An n-joint serial chain, axes cycling z, y, x, 0.1 m links."""
    axes = ('0 0 1', '0 1 0', '1 0 0')
    links = [link(f'l{i}', m=1.0 / (1 + 0.1 * i), cx=0.05, ixx=0.002, iyy=0.003, izz=0.004)
             for i in range(n)]
    joints = [joint(f'j{i}', 'base' if i == 0 else f'l{i - 1}', f'l{i}', 'revolute', axes[i % 3],
                    xyz=f'{0 if i == 0 else 0.1} 0 0') for i in range(n)]
    return robot(links, joints, name=f'chain{n}')


def gripper_arm() -> str:
    """A two-joint arm with a two-finger gripper whose second finger mimics the first."""
    links = [link('l1'), link('l2'), link('finger_a', m=0.3, cx=0.05),
             link('finger_b', m=0.3, cx=0.05)]
    joints = [joint('j1', 'base', 'l1', axis='0 0 1'),
              joint('j2', 'l1', 'l2', axis='0 1 0', xyz='0.5 0 0'),
              joint('finger_a_joint', 'l2', 'finger_a', 'prismatic', '0 1 0', xyz='0.5 0 0',
                    lower=0.0, upper=0.04),
              joint('finger_b_joint', 'l2', 'finger_b', 'prismatic', '0 1 0', xyz='0.5 0 0',
                    lower=-0.04, upper=0.0,
                    extra='<mimic joint="finger_a_joint" multiplier="-1" offset="0"/>')]
    return robot(links, joints, name='gripper_arm')


def singular_off_neutral() -> str:
    """Mass matrix singular at j2 = +-pi/2 only: a massless first link, and a second link whose
    mass lies on a line that joint 2 turns onto joint 1's axis."""
    links = ['<link name="l1"><inertial><mass value="0"/><inertia ixx="0" iyy="0" izz="0" '
             'ixy="0" ixz="0" iyz="0"/></inertial></link>',
             '<link name="l2"><inertial><mass value="1"/><origin xyz="0.3 0 0"/><inertia '
             'ixx="0" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>']
    joints = [joint('j1', 'base', 'l1', axis='0 0 1'),
              joint('j2', 'l1', 'l2', axis='0 1 0', lower=-2.0, upper=2.0)]
    return robot(links, joints, name='singular')
